"""Alarms on the wire."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import BaseModel, Field

from app.models.monitoring import AlarmKind, AlarmLevel, AlarmState
from app.schemas import ORM, Strict


class CommentOut(BaseModel):
    at: dt.datetime
    username: str | None
    text: str


class AlarmOut(BaseModel):
    id: int
    cell_id: int
    robot_id: int | None
    kind: AlarmKind
    level: AlarmLevel
    state: AlarmState
    message: str
    raised_value_mm: float | None = Field(
        description="the value (mm) when the alarm was raised, or last escalated: what its "
        "message states"
    )
    value_mm: float | None = Field(description="the latest check's value (mm) while open")
    sets_stop_flag: bool
    raised_at: dt.datetime
    acknowledged_at: dt.datetime | None
    acknowledged_by: str | None
    cleared_at: dt.datetime | None
    cleared_by: str | None
    condition_cleared_at: dt.datetime | None
    check_id: int | None
    last_check_id: int | None
    comments: list[CommentOut] = Field(default_factory=list)
    recalibration_id: int | None = Field(
        None, description="the recalibration this alarm proposed (dashboard: /jobs/{id})"
    )


class AlarmAction(Strict):
    comment: str = Field("", max_length=2000)


class AlarmClear(AlarmAction):
    rebaseline: bool = Field(
        False,
        description="the device was re-seated (device alarms only): the next check becomes "
        "the new check baseline, taken with the device where it is now; later checks measure "
        "drift from it and take the device's move out of the model error",
    )


class CommentIn(Strict):
    text: str = Field(min_length=1, max_length=2000)


class NotificationOut(ORM):
    id: int
    alarm_id: int
    event: str
    url: str
    state: Literal["pending", "sent", "failed"]
    attempts: int
    last_error: str | None
    created_at: dt.datetime
    sent_at: dt.datetime | None
