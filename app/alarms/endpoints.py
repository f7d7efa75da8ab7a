"""/api/v1/alarms: list, acknowledge, clear, comment; webhook deliveries."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query
from sqlalchemy import select
from sqlalchemy.orm import joinedload, selectinload

from app.alarms import service
from app.alarms.schemas import (
    AlarmAction,
    AlarmClear,
    AlarmOut,
    CommentIn,
    CommentOut,
    NotificationOut,
)
from app.deps import CurrentOperator, CurrentViewer, PageDep, QueueDep, SessionDep, SettingsDep
from app.models import Alarm, AlarmComment, Notification
from app.pagination import Page, paginate
from app.schemas import Id

router = APIRouter(prefix="/api/v1", tags=["alarms"])


# what alarm_out reads, loaded with the page: three statements for any number of alarms
LIST_OPTIONS = (
    joinedload(Alarm.acknowledged_by),
    joinedload(Alarm.cleared_by),
    selectinload(Alarm.comments).joinedload(AlarmComment.user),
)


def alarm_out(alarm: Alarm, recalibration_id: int | None = None) -> AlarmOut:
    return AlarmOut(
        id=alarm.id,
        cell_id=alarm.cell_id,
        robot_id=alarm.robot_id,
        kind=alarm.kind,
        level=alarm.level,
        state=alarm.state,
        message=alarm.message,
        raised_value_mm=alarm.raised_value_mm,
        value_mm=alarm.value_mm,
        sets_stop_flag=alarm.sets_stop_flag,
        raised_at=alarm.raised_at,
        acknowledged_at=alarm.acknowledged_at,
        acknowledged_by=alarm.acknowledged_by.username if alarm.acknowledged_by else None,
        cleared_at=alarm.cleared_at,
        cleared_by=alarm.cleared_by.username if alarm.cleared_by else None,
        condition_cleared_at=alarm.condition_cleared_at,
        check_id=alarm.check_id,
        last_check_id=alarm.last_check_id,
        comments=[
            CommentOut(at=c.at, username=c.user.username if c.user else None, text=c.text)
            for c in alarm.comments
        ],
        recalibration_id=recalibration_id,
    )


@router.get("/alarms", response_model=Page[AlarmOut])
def list_alarms(
    db: SessionDep,
    user: CurrentViewer,
    page: PageDep,
    state: Annotated[
        Literal["open", "raised", "acknowledged", "cleared"] | None,
        Query(description="open = raised or acknowledged"),
    ] = None,
    cell_id: Annotated[Id | None, Query()] = None,
    robot_id: Annotated[Id | None, Query()] = None,
    kind: Annotated[Literal["robot", "device"] | None, Query()] = None,
) -> dict[str, Any]:
    stmt = select(Alarm).options(*LIST_OPTIONS).order_by(Alarm.id.desc())
    if state == "open":
        stmt = stmt.where(Alarm.state.in_(service.OPEN_STATES))
    elif state is not None:
        stmt = stmt.where(Alarm.state == state)
    for col, value in ((Alarm.cell_id, cell_id), (Alarm.robot_id, robot_id), (Alarm.kind, kind)):
        if value is not None:
            stmt = stmt.where(col == value)
    out = paginate(db, stmt, page.limit, page.offset)
    proposed = service.proposed_recalibrations(db, [a.id for a in out["items"]])
    out["items"] = [alarm_out(a, proposed.get(a.id)) for a in out["items"]]
    return out


@router.get("/alarms/{alarm_id}", response_model=AlarmOut)
def get_alarm(alarm_id: Id, db: SessionDep, user: CurrentViewer) -> AlarmOut:
    alarm = service.get(db, alarm_id)
    return alarm_out(alarm, service.proposed_recalibrations(db, [alarm.id]).get(alarm.id))


@router.post("/alarms/{alarm_id}/acknowledge", response_model=AlarmOut)
def acknowledge(
    alarm_id: Id,
    body: AlarmAction,
    db: SessionDep,
    user: CurrentOperator,
    queue: QueueDep,
    settings: SettingsDep,
) -> AlarmOut:
    alarm = service.acknowledge(db, queue, settings, service.get(db, alarm_id), user, body.comment)
    return alarm_out(alarm)


@router.post("/alarms/{alarm_id}/clear", response_model=AlarmOut)
def clear(
    alarm_id: Id,
    body: AlarmClear,
    db: SessionDep,
    user: CurrentOperator,
    queue: QueueDep,
    settings: SettingsDep,
) -> AlarmOut:
    """Clear the alarm (releases the stop flag it set). A condition that persists is raised
    again by the next check."""
    alarm = service.clear(
        db, queue, settings, service.get(db, alarm_id), user, body.comment,
        rebaseline=body.rebaseline,
    )  # fmt: skip
    return alarm_out(alarm)


@router.post("/alarms/{alarm_id}/comments", response_model=AlarmOut, status_code=201)
def add_comment(alarm_id: Id, body: CommentIn, db: SessionDep, user: CurrentOperator) -> AlarmOut:
    alarm = service.get(db, alarm_id)
    service.comment(db, alarm, user, body.text)
    return alarm_out(alarm)


@router.get("/alarms/{alarm_id}/notifications", response_model=list[NotificationOut])
def notifications(alarm_id: Id, db: SessionDep, user: CurrentViewer) -> list[Notification]:
    service.get(db, alarm_id)
    return list(
        db.scalars(
            select(Notification).where(Notification.alarm_id == alarm_id).order_by(Notification.id)
        )
    )
