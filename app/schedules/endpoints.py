"""Schedules: viewers read them; changing them is plant policy (admins, audited)."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any

from fastapi import APIRouter, Query, status
from sqlalchemy import select

from app import audit
from app.deps import CurrentAdmin, CurrentViewer, PageDep, SessionDep
from app.errors import ProblemError, not_found
from app.models import Schedule
from app.pagination import Page, paginate
from app.robots.service import get_robot
from app.schedules.schemas import ScheduleCreate, ScheduleOut, ScheduleUpdate
from app.schemas import Id

router = APIRouter(prefix="/api/v1", tags=["schedules"])


def _get(db: Any, schedule_id: int) -> Schedule:
    schedule = db.get(Schedule, schedule_id)
    if schedule is None:
        raise not_found(f"schedule {schedule_id}", "path.schedule_id")
    return schedule


@router.get("/schedules", response_model=Page[ScheduleOut])
def list_schedules(
    db: SessionDep,
    user: CurrentViewer,
    page: PageDep,
    robot_id: Annotated[Id | None, Query()] = None,
) -> dict[str, Any]:
    stmt = select(Schedule).order_by(Schedule.id)
    if robot_id is not None:
        stmt = stmt.where(Schedule.robot_id == robot_id)
    return paginate(db, stmt, page.limit, page.offset)


@router.post("/schedules", response_model=ScheduleOut, status_code=201)
def create_schedule(body: ScheduleCreate, db: SessionDep, user: CurrentAdmin) -> Schedule:
    """Admins: when a robot's checks fall due is plant policy; audited."""
    get_robot(db, body.robot_id, "body.robot_id")
    schedule = Schedule(**body.model_dump(exclude={"reason"}))
    db.add(schedule)
    db.flush()
    audit.record(
        db, user, "schedule.create", "schedule", schedule.id, robot_id=schedule.robot_id,
        new=_values(schedule), reason=body.reason,
    )  # fmt: skip
    return schedule


@router.get("/schedules/{schedule_id}", response_model=ScheduleOut)
def get_schedule(schedule_id: Id, db: SessionDep, user: CurrentViewer) -> Schedule:
    return _get(db, schedule_id)


@router.patch("/schedules/{schedule_id}", response_model=ScheduleOut)
def update_schedule(
    schedule_id: Id, body: ScheduleUpdate, db: SessionDep, user: CurrentAdmin
) -> Schedule:
    """Admins, with a ``reason``: audited with the old and new values."""
    schedule = _get(db, schedule_id)
    changes = body.model_dump(exclude_unset=True, exclude={"reason"})
    if changes.get("enabled", True) is None:
        raise ProblemError(422, "may not be null", field="body.enabled")
    changed = audit.apply_changes(schedule, changes)
    if schedule.interval_s is None and schedule.cron is None:
        raise ProblemError(422, "give interval_s or cron", field="body.interval_s")
    if schedule.interval_s is not None and schedule.cron is not None:
        raise ProblemError(
            422, "give only one of interval_s and cron (set the other to null)", field="body.cron"
        )
    db.flush()
    if changed:
        audit.record(
            db, user, "schedule.update", "schedule", schedule.id, robot_id=schedule.robot_id,
            changes=_jsonable(changed), reason=body.reason,
        )  # fmt: skip
    return schedule


@router.delete("/schedules/{schedule_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_schedule(
    schedule_id: Id,
    db: SessionDep,
    user: CurrentAdmin,
    reason: Annotated[
        str, Query(min_length=3, max_length=1000, description="why (audited with its values)")
    ],
) -> None:
    """Admins, with a ``reason`` (audited with the schedule's values)."""
    schedule = _get(db, schedule_id)
    audit.record(
        db, user, "schedule.delete", "schedule", schedule.id, robot_id=schedule.robot_id,
        old=_values(schedule), reason=reason,
    )  # fmt: skip
    db.delete(schedule)


def _jsonable(v: Any) -> Any:
    """Times as ISO 8601 (the audit entry is JSON)."""
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    return v.isoformat() if isinstance(v, dt.datetime) else v


def _values(schedule: Schedule) -> dict[str, Any]:
    return _jsonable(
        {k: getattr(schedule, k) for k in ("kind", "interval_s", "cron", "enabled", "next_due_at")}
    )
