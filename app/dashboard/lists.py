"""The dashboard's long lists, a page at a time with their total: alarms, sessions, jobs and a
robot's check history, each filtered by a :mod:`app.dashboard.filters` query."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session

from app.dashboard.filters import PAGE_SIZE, AlarmQuery, JobQuery, ListQuery, SessionQuery
from app.models import Alarm, CheckResult, Job, MeasurementSession, Reading, Recalibration

T = TypeVar("T")
OPEN_STATES = ("raised", "acknowledged")


@dataclass(frozen=True)
class Page(Generic[T]):
    items: list[T]
    total: int
    offset: int
    limit: int

    @property
    def first(self) -> int:  # 1-based, for "51-100 of 230"
        return self.offset + 1 if self.items else 0

    @property
    def last(self) -> int:
        return self.offset + len(self.items)

    @property
    def prev_offset(self) -> int | None:
        return max(self.offset - self.limit, 0) if self.offset > 0 else None

    @property
    def next_offset(self) -> int | None:
        return self.offset + self.limit if self.last < self.total else None


def _page(db: Session, stmt: Select[Any], offset: int, limit: int = PAGE_SIZE) -> Page[Any]:
    total = db.scalar(select(func.count()).select_from(stmt.order_by(None).subquery())) or 0
    rows = db.execute(stmt.offset(offset).limit(limit)).all()
    items = [r[0] if len(r) == 1 else tuple(r) for r in rows]
    return Page(items, int(total), offset, limit)


def _window(stmt: Any, column: Any, q: ListQuery) -> Any:
    lo, hi = q.window
    if lo is not None:
        stmt = stmt.where(column >= lo)
    if hi is not None:
        stmt = stmt.where(column < hi)
    return stmt


def alarm_select(q: AlarmQuery) -> Select[Any]:
    stmt = select(Alarm).order_by(Alarm.raised_at.desc(), Alarm.id.desc())
    if q.state == "open":
        stmt = stmt.where(Alarm.state.in_(OPEN_STATES))
    elif q.state != "all":
        stmt = stmt.where(Alarm.state == q.state)
    if q.cell_id is not None:
        stmt = stmt.where(Alarm.cell_id == q.cell_id)
    if q.kind:
        stmt = stmt.where(Alarm.kind == q.kind)
    return _window(stmt, Alarm.raised_at, q)


def alarms(db: Session, q: AlarmQuery) -> Page[Alarm]:
    return _page(db, alarm_select(q), q.offset)


def proposed_recalibrations(db: Session, alarm_ids: list[int]) -> dict[int, Recalibration]:
    """The recalibration each alarm proposed (the newest, if several)."""
    if not alarm_ids:
        return {}
    rows = db.scalars(
        select(Recalibration)
        .where(Recalibration.alarm_id.in_(alarm_ids))
        .order_by(Recalibration.id)
    )
    return {r.alarm_id: r for r in rows if r.alarm_id is not None}


def sessions(db: Session, q: SessionQuery) -> Page[tuple[MeasurementSession, int]]:
    counts = (
        select(Reading.session_id, func.count().label("n")).group_by(Reading.session_id).subquery()
    )
    stmt = (
        select(MeasurementSession, func.coalesce(counts.c.n, 0))
        .outerjoin(counts, counts.c.session_id == MeasurementSession.id)
        .order_by(MeasurementSession.id.desc())
    )
    if q.cell_id is not None:
        stmt = stmt.where(MeasurementSession.cell_id == q.cell_id)
    if q.kind:
        stmt = stmt.where(MeasurementSession.kind == q.kind)
    return _page(db, _window(stmt, MeasurementSession.created_at, q), q.offset)


def routine(stmt: Select[Any]) -> Select[Any]:
    """Leave out routine checks: scheduled check jobs (a check set, no recalibration)."""
    return stmt.where(~((Job.kind == "check") & Job.check_set_id.is_not(None)
                        & Job.recalibration_id.is_(None)))  # fmt: skip


def jobs(db: Session, q: JobQuery) -> Page[Job]:
    stmt = select(Job).order_by(Job.id.desc())
    if not q.routine:
        stmt = routine(stmt)
    if q.cell_id is not None:
        stmt = stmt.where(Job.cell_id == q.cell_id)
    if q.kind:
        stmt = stmt.where(Job.kind == q.kind)
    if q.state:
        stmt = stmt.where(Job.state == q.state)
    return _page(db, _window(stmt, Job.created_at, q), q.offset)


def routine_count(db: Session) -> int:
    every = select(func.count()).select_from(Job)
    rest = select(func.count()).select_from(routine(select(Job)).subquery())
    return int((db.scalar(every) or 0) - (db.scalar(rest) or 0))


def recalibrations(db: Session, q: JobQuery, limit: int = 20) -> Page[Recalibration]:
    stmt = select(Recalibration).order_by(Recalibration.id.desc())
    if q.cell_id is not None:
        stmt = stmt.where(Recalibration.cell_id == q.cell_id)
    if q.state:
        stmt = stmt.where(Recalibration.state == q.state)
    return _page(db, _window(stmt, Recalibration.created_at, q), 0, limit)


def check_select(robot_id: int, q: ListQuery) -> Select[Any]:
    stmt = (
        select(CheckResult)
        .where(CheckResult.robot_id == robot_id)
        .order_by(CheckResult.measured_at.desc(), CheckResult.id.desc())
    )
    return _window(stmt, CheckResult.measured_at, q)


def checks(db: Session, robot_id: int, q: ListQuery) -> Page[CheckResult]:
    return _page(db, check_select(robot_id, q), q.offset)
