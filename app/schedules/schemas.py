"""Schedules on the wire."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import Field, model_validator

from app.robots.schemas import PolicyReason
from app.schemas import ORM, BodyId, Strict, Timestamp

CRON_PATTERN = r"^\S+( \S+){4}$"


class ScheduleCreate(Strict):
    """Admins (check schedules are plant policy); audited."""

    robot_id: BodyId
    kind: Literal["check"] = "check"
    interval_s: int | None = Field(None, gt=0, le=366 * 86400)
    cron: str | None = Field(None, pattern=CRON_PATTERN, description="5 fields, UTC")
    enabled: bool = True
    next_due_at: Timestamp | None = None
    reason: PolicyReason | None = None

    @model_validator(mode="after")
    def _one_of(self) -> ScheduleCreate:
        if (self.interval_s is None) == (self.cron is None):
            raise ValueError("give exactly one of interval_s and cron")
        return self


class ScheduleUpdate(Strict):
    """Admins: audited with the old and new values and ``reason``."""

    interval_s: int | None = Field(None, gt=0, le=366 * 86400)
    cron: str | None = Field(None, pattern=CRON_PATTERN)
    enabled: bool | None = None
    next_due_at: Timestamp | None = None
    reason: PolicyReason


class ScheduleOut(ORM):
    id: int
    robot_id: int
    kind: str
    interval_s: int | None
    cron: str | None
    enabled: bool
    next_due_at: dt.datetime | None
    last_run_at: dt.datetime | None
    created_at: dt.datetime
