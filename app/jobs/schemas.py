"""Jobs on the wire."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any, Literal

from pydantic import Field

from app.schemas import ORM, Finite, Strict

JobKind = Literal["check", "calibration"]
Joints = Annotated[list[Finite], Field(min_length=1, max_length=12)]


class TargetIn(Strict):
    joints_deg: Joints
    position: int | None = Field(None, ge=1, le=5, description="default: the job's position")


class JobCreate(Strict):
    cell_id: int
    kind: JobKind = "check"
    position: int | None = Field(
        None, ge=1, le=5, description="fixture position; default: the fixture's home position"
    )
    targets: list[TargetIn] = Field(min_length=1, max_length=1000)


class TargetOut(ORM):
    id: int
    seq: int
    position: int
    joints_deg: list[float]


class JobOut(ORM):
    id: int
    cell_id: int
    robot_id: int
    kind: JobKind
    state: str
    position: int | None
    session_id: int | None
    plan: dict[str, Any]
    failure_reason: str | None
    created_at: dt.datetime
    updated_at: dt.datetime
    dispatched_at: dt.datetime | None
    finished_at: dt.datetime | None


class JobDetail(JobOut):
    targets: list[TargetOut] = Field(default_factory=list)
    n_readings: int = 0
