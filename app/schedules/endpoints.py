"""Operator routes for schedules."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, status
from sqlalchemy import select

from app.deps import CurrentOperator, CurrentViewer, PageDep, SessionDep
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
def create_schedule(body: ScheduleCreate, db: SessionDep, user: CurrentOperator) -> Schedule:
    get_robot(db, body.robot_id, "body.robot_id")
    schedule = Schedule(**body.model_dump())
    db.add(schedule)
    db.flush()
    return schedule


@router.get("/schedules/{schedule_id}", response_model=ScheduleOut)
def get_schedule(schedule_id: Id, db: SessionDep, user: CurrentViewer) -> Schedule:
    return _get(db, schedule_id)


@router.patch("/schedules/{schedule_id}", response_model=ScheduleOut)
def update_schedule(
    schedule_id: Id, body: ScheduleUpdate, db: SessionDep, user: CurrentOperator
) -> Schedule:
    schedule = _get(db, schedule_id)
    changes = body.model_dump(exclude_unset=True)
    if changes.get("enabled", True) is None:
        raise ProblemError(422, "may not be null", field="body.enabled")
    for key, value in changes.items():
        setattr(schedule, key, value)
    if schedule.interval_s is None and schedule.cron is None:
        raise ProblemError(422, "give interval_s or cron", field="body.interval_s")
    if schedule.interval_s is not None and schedule.cron is not None:
        raise ProblemError(
            422, "give only one of interval_s and cron (set the other to null)", field="body.cron"
        )
    db.flush()
    return schedule


@router.delete("/schedules/{schedule_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_schedule(schedule_id: Id, db: SessionDep, user: CurrentOperator) -> None:
    db.delete(_get(db, schedule_id))
