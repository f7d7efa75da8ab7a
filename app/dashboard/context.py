"""What the pages and their live parts render: one builder per part, so a page's first render
and its live updates (app.dashboard.live) are the same template on the same data."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from app.clock import now as utcnow
from app.clock import wall_now
from app.dashboard import lists, queries
from app.dashboard.auth import SESSION_COOKIE, cookie_user
from app.dashboard.filters import AlarmQuery
from app.deps import SessionDep
from app.models import Alarm, Cell, Robot, User
from app.settings import Settings

# what an alarm's value is, by kind (docs/monitoring.md)
VALUE_LABEL = {"robot": "robot drift", "device": "device offset"}


def page_user(request: Request, db: SessionDep) -> User | None:
    return cookie_user(db, request.cookies.get(SESSION_COOKIE))


PageUser = Annotated[User | None, Depends(page_user)]


def fleet(db: Session, settings: Settings) -> dict[str, Any]:
    rows = queries.fleet(db, wall_now(), utcnow(), settings.heartbeat_timeout_s,
                         settings.check_overdue_grace_s)  # fmt: skip
    counts = {s: sum(1 for r in rows if r.status == s) for s in queries.STATUSES}
    return {"rows": rows, "counts": counts, "heartbeat_timeout_s": settings.heartbeat_timeout_s}


def robot_status(db: Session, robot: Robot, settings: Settings) -> dict[str, Any]:
    cell = db.get(Cell, robot.cell_id)
    alarms = queries.alarms(db, "open", robot_id=robot.id)
    row = None
    if cell is not None:  # the fleet's judgement of this one cell: "ok" only with evidence
        levels = [a.level for a in alarms]
        worst = "alarm" if "alarm" in levels else "warning" if levels else None
        row = queries.FleetRow(cell, robot, worst_open=worst)
        queries.evidence(db, [row], wall_now(), utcnow(), settings.heartbeat_timeout_s,
                         settings.check_overdue_grace_s)  # fmt: skip
    return {"robot": robot, "cell": cell, "alarms": alarms, "row": row}


def device_alarms(db: Session, robot_id: int) -> list[Alarm]:
    """The robot's open device alarms (the job page: a recalibration does not answer them)."""
    return [a for a in queries.alarms(db, "open", robot_id=robot_id) if a.kind == "device"]


def alarm_level_mm(alarm: Alarm, robots: dict[int, Robot]) -> float | None:
    robot = robots.get(alarm.robot_id) if alarm.robot_id is not None else None
    if robot is None:
        return None
    return robot.alarm_level_mm if alarm.level == "alarm" else robot.warning_level_mm


def alarms(db: Session, user: User, q: AlarmQuery) -> dict[str, Any]:
    page = lists.alarms(db, q)
    ids = [a.id for a in page.items]
    robots = {
        r.id: r for r in db.query(Robot).filter(Robot.id.in_({a.robot_id for a in page.items}))
    }
    return {
        "page": page,
        "q": q,
        "can_operate": user.role != "viewer",
        "comments": queries.comments(db, ids),
        "names": queries.usernames(db),
        "cell_names": {c.id: c.name for c in queries.cells(db)},
        "proposed": lists.proposed_recalibrations(db, ids),
        "levels_mm": {a.id: alarm_level_mm(a, robots) for a in page.items},
        "value_label": VALUE_LABEL,
    }
