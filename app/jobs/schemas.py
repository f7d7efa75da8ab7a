"""Jobs on the wire."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any

from pydantic import Field

from app.models.jobs import JobKind, JobPurpose, JobState
from app.schemas import ORM, BodyId, JointDeg, Strict

Joints = Annotated[list[JointDeg], Field(min_length=1, max_length=12)]


class TargetIn(Strict):
    joints_deg: Joints
    position: int | None = Field(None, ge=1, le=5, description="default: the job's position")


class JobCreate(Strict):
    cell_id: BodyId
    kind: JobKind = JobKind.CHECK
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
    purpose: JobPurpose  # only check jobs with a check set are evaluated
    check_set_id: int | None
    recalibration_id: int | None
    state: JobState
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
