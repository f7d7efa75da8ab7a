"""Read-only data for the pages (the pages never write; actions go through the REST API).

The fleet overview is a fixed handful of statements whatever the fleet size: cells with their
robots, the last ``SPARK_N`` checks of every robot in one statement (a LIMIT subquery per
robot on the ``ix_check_results_robot_id_evaluated_at`` index, three columns only), and open
alarms counted per cell and level.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from sqlalchemy import func, select, union_all
from sqlalchemy.orm import Session

from app.auth import repository as auth_repository
from app.models import (
    Alarm,
    AlarmComment,
    ApiToken,
    Cell,
    CheckResult,
    GatewayToken,
    MeasurementSession,
    ParameterVersion,
    Reading,
    Recalibration,
    Robot,
    Schedule,
    User,
)

SPARK_N = 30
OPEN_STATES = ("raised", "acknowledged")


class LastCheck(NamedTuple):
    evaluated_at: dt.datetime
    robot_drift_mm: float | None


@dataclass
class Liveness:
    """What the fleet page judges a cell's connection by: its last heartbeat's age on the wall
    clock (the gateway's own liveness, ``heartbeat_timeout_s``) and on the plant's clock, and
    the PLC link its bridge last reported. Two different things: a cell not heard within the
    timeout by the wall clock is **silent** (``stale``: the service has not heard the bridge
    or cell, "service unreachable"); one heard in time whose heartbeat is older than the
    timeout on the plant's clock is **behind the plant clock** (``behind_s``: a simulated
    plant running faster than the cell keeps pace with, e.g. a demo under load), which is
    no unreachable service."""

    stale: bool  # silent: no heartbeat within the timeout on the wall clock (or never)
    age_s: float | None  # the last heartbeat's age on the wall clock; None: never heard
    # connected | PLC unreachable | service unreachable | behind the plant clock | not reported
    link: str
    behind_s: float | None = None  # heard in time; its heartbeat's age on the plant's clock

    @property
    def behind(self) -> bool:
        return self.behind_s is not None


def liveness(cell: Cell, wall: dt.datetime, plant: dt.datetime, timeout_s: float) -> Liveness:
    """Silent (``stale``, "service unreachable") when its last heartbeat is older than the
    timeout on the wall clock, or never came; else behind the plant clock when that heartbeat
    is older than the timeout on the plant's clock; else the PLC link its bridge reported."""
    wall_age = (wall - cell.last_heartbeat_at).total_seconds() if cell.last_heartbeat_at else None
    plant_age = (plant - cell.last_heard_at).total_seconds() if cell.last_heard_at else None
    if wall_age is None or wall_age > timeout_s:
        return Liveness(True, wall_age, "service unreachable")
    if plant_age is not None and plant_age > timeout_s:
        return Liveness(False, wall_age, "behind the plant clock", behind_s=plant_age)
    if cell.plc_link == "unreachable":
        link = "PLC unreachable"
    elif cell.plc_link == "connected":
        link = "connected"
    else:
        link = "not reported"
    return Liveness(False, wall_age, link)


# a row's status, worst first: what the pill says; "ok" only with a check and a live cell
STATUSES = ("alarm", "warning", "stale", "behind", "unchecked", "overdue", "ok")


@dataclass
class FleetRow:
    cell: Cell
    robot: Robot | None
    last_check: LastCheck | CheckResult | None = None
    drift_mm: list[float] = field(default_factory=list)
    open_alarms: int = 0
    worst_open: str | None = None
    checked_at: dt.datetime | None = None  # the last check of any kind (a baseline too)
    overdue_since: dt.datetime | None = None  # the earliest overdue schedule's due time
    overdue_s: float | None = None  # how long past it, on the plant's clock
    live: Liveness | None = None

    @property
    def level(self) -> str:
        """ok | warning | alarm: the cell's level, raised by any open alarm's level."""
        levels = ["ok", "warning", "alarm"]
        worst = max(levels.index(self.cell.alarm_level), levels.index(self.worst_open or "ok"))
        return levels[worst]

    @property
    def status(self) -> str:
        """The alarm level, else what keeps the cell from being ok: its heartbeat is stale
        (silent) or behind the plant clock, its robot was never checked, or a check schedule
        is overdue (:data:`STATUSES`). A cell without a robot has nothing to check: its level
        and liveness only."""
        if self.level != "ok":
            return self.level
        if self.live is not None and self.live.stale:
            return "stale"
        if self.live is not None and self.live.behind:
            return "behind"
        if self.robot is not None and self.checked_at is None:
            return "unchecked"
        if self.overdue_since is not None:
            return "overdue"
        return "ok"


def fleet(
    db: Session,
    wall: dt.datetime,
    plant: dt.datetime,
    heartbeat_timeout_s: float,
    overdue_grace_s: float,
) -> list[FleetRow]:
    """The fleet's rows: ``wall`` and ``plant`` are the two clocks' now, the heartbeat
    timeout and the schedules' overdue grace the service's settings."""
    cells = db.execute(
        select(Cell, Robot).outerjoin(Robot, Robot.cell_id == Cell.id).order_by(Cell.name)
    ).all()
    rows = {c.id: FleetRow(c, r) for c, r in cells}
    # the last SPARK_N checks of each robot: one statement of index-driven LIMIT subqueries
    # (a window function over all checks would rank the whole year first)
    robot_ids = [r.id for _, r in cells if r is not None]
    by_cell: dict[int, list[LastCheck]] = {}
    for chunk in range(0, len(robot_ids), 400):  # SQLite: at most 500 terms in a compound
        parts = [
            select(CheckResult.cell_id, CheckResult.evaluated_at, CheckResult.robot_drift_mm)
            .where(CheckResult.robot_id == rid, CheckResult.is_baseline.is_(False))
            .order_by(CheckResult.evaluated_at.desc())
            .limit(SPARK_N)
            .subquery()
            .select()
            for rid in robot_ids[chunk : chunk + 400]
        ]
        stmt = union_all(*parts) if len(parts) > 1 else parts[0]
        for cell_id, at, drift in db.execute(stmt):
            by_cell.setdefault(cell_id, []).append(LastCheck(at, drift))
    for cell_id, checks in by_cell.items():
        checks.sort(key=lambda c: c.evaluated_at)
        rows[cell_id].last_check = checks[-1]
        rows[cell_id].drift_mm = [c.robot_drift_mm or 0.0 for c in checks]
    for cell_id, level, n in db.execute(
        select(Alarm.cell_id, Alarm.level, func.count())
        .where(Alarm.state.in_(OPEN_STATES))
        .group_by(Alarm.cell_id, Alarm.level)
    ):
        row = rows.get(cell_id)
        if row is not None:
            row.open_alarms += int(n)
            if row.worst_open != "alarm":
                row.worst_open = level
    evidence(db, list(rows.values()), wall, plant, heartbeat_timeout_s, overdue_grace_s)
    return list(rows.values())


def evidence(
    db: Session,
    rows: list[FleetRow],
    wall: dt.datetime,
    plant: dt.datetime,
    heartbeat_timeout_s: float,
    overdue_grace_s: float,
) -> None:
    """What a row's "ok" needs besides its level: each robot's last check of any kind, its
    earliest overdue check schedule, and the cell's liveness (two statements whatever the
    number of rows)."""
    by_robot = {r.robot.id: r for r in rows if r.robot is not None}
    ids = list(by_robot)
    for robot_id, at in db.execute(
        select(CheckResult.robot_id, func.max(CheckResult.evaluated_at))
        .where(CheckResult.robot_id.in_(ids))
        .group_by(CheckResult.robot_id)
    ):
        by_robot[robot_id].checked_at = _aware(at)
    late = plant - dt.timedelta(seconds=overdue_grace_s)
    due_at = func.coalesce(Schedule.next_due_at, Schedule.created_at)  # none yet: due at once
    for robot_id, due in db.execute(
        select(Schedule.robot_id, func.min(due_at))
        .where(Schedule.robot_id.in_(ids), Schedule.enabled.is_(True), Schedule.kind == "check")
        .where(due_at < late)
        .group_by(Schedule.robot_id)
    ):
        row = by_robot[robot_id]
        row.overdue_since = _aware(due)
        row.overdue_s = (plant - row.overdue_since).total_seconds()
    for row in rows:
        row.live = liveness(row.cell, wall, plant, heartbeat_timeout_s)


def _aware(t: dt.datetime) -> dt.datetime:
    """SQLite hands an aggregate's datetime back without its zone: UTC."""
    return t if t.tzinfo else t.replace(tzinfo=dt.UTC)


def checks(db: Session, robot_id: int, limit: int = 50) -> list[CheckResult]:
    return list(
        db.scalars(
            select(CheckResult)
            .where(CheckResult.robot_id == robot_id)
            .order_by(CheckResult.evaluated_at.desc())
            .limit(limit)
        )
    )


def versions(db: Session, robot_id: int) -> list[ParameterVersion]:
    return list(
        db.scalars(
            select(ParameterVersion)
            .where(ParameterVersion.robot_id == robot_id)
            .order_by(ParameterVersion.version.desc())
        )
    )


def std_errors(version: ParameterVersion | None) -> list[dict[str, Any]]:
    """The identified errors with their standard errors (units as stored: mm or deg)."""
    if version is None:
        return []
    return [e for e in version.result.get("errors", []) if isinstance(e, dict)]


def schedules(db: Session, robot_id: int) -> list[Schedule]:
    return list(db.scalars(select(Schedule).where(Schedule.robot_id == robot_id)))


def alarms(
    db: Session, state: str | None = "open", robot_id: int | None = None, limit: int = 200
) -> list[Alarm]:
    stmt = select(Alarm).order_by(Alarm.raised_at.desc()).limit(limit)
    if state == "open":
        stmt = stmt.where(Alarm.state.in_(OPEN_STATES))
    elif state:
        stmt = stmt.where(Alarm.state == state)
    if robot_id is not None:
        stmt = stmt.where(Alarm.robot_id == robot_id)
    return list(db.scalars(stmt))


def comments(db: Session, alarm_ids: list[int]) -> dict[int, list[tuple[AlarmComment, str]]]:
    out: dict[int, list[tuple[AlarmComment, str]]] = {}
    if not alarm_ids:
        return out
    rows = db.execute(
        select(AlarmComment, User.username)
        .outerjoin(User, User.id == AlarmComment.user_id)
        .where(AlarmComment.alarm_id.in_(alarm_ids))
        .order_by(AlarmComment.at)
    )
    for c, name in rows:
        out.setdefault(c.alarm_id, []).append((c, name or "?"))
    return out


def usernames(db: Session) -> dict[int, str]:
    return {u.id: u.username for u in db.scalars(select(User))}


def recalibrations(db: Session, robot_id: int | None = None, limit: int = 100) -> list[Any]:
    stmt = select(Recalibration).order_by(Recalibration.id.desc()).limit(limit)
    if robot_id is not None:
        stmt = stmt.where(Recalibration.robot_id == robot_id)
    return list(db.scalars(stmt))


def sessions(db: Session, limit: int = 200) -> list[tuple[MeasurementSession, int]]:
    counts = (
        select(Reading.session_id, func.count().label("n")).group_by(Reading.session_id).subquery()
    )
    rows = db.execute(
        select(MeasurementSession, func.coalesce(counts.c.n, 0))
        .outerjoin(counts, counts.c.session_id == MeasurementSession.id)
        .order_by(MeasurementSession.id.desc())
        .limit(limit)
    )
    return [(s, int(n)) for s, n in rows]


def readings(db: Session, session_id: int, limit: int = 1000) -> list[Reading]:
    return list(
        db.scalars(
            select(Reading)
            .where(Reading.session_id == session_id)
            .order_by(Reading.id)
            .limit(limit)
        )
    )


def users(db: Session) -> list[User]:
    return list(db.scalars(select(User).order_by(User.id)))


def api_tokens(db: Session, user_id: int) -> list[ApiToken]:
    return list(db.scalars(auth_repository.api_tokens_listing(user_id)))


def gateway_tokens(db: Session) -> list[tuple[GatewayToken, str]]:
    rows = db.execute(
        select(GatewayToken, Cell.name)
        .join(Cell, Cell.id == GatewayToken.cell_id)
        .order_by(GatewayToken.id)
    )
    return [(t, n) for t, n in rows]


def cells(db: Session) -> list[Cell]:
    return list(db.scalars(select(Cell).order_by(Cell.name)))
