"""Jobs on the wire."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any, Literal

from pydantic import Field

from app.schemas import ORM, BodyId, JointDeg, Strict

JobKind = Literal["check", "calibration"]
Joints = Annotated[list[JointDeg], Field(min_length=1, max_length=12)]


class TargetIn(Strict):
    joints_deg: Joints
    position: int | None = Field(None, ge=1, le=5, description="default: the job's position")


class JobCreate(Strict):
    cell_id: BodyId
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
    # check jobs: "check" (against the check set's baseline), "baseline" (the check set's
    # first) or "validation" (of a recalibration's candidate); a recalibration's position
    # measurements: "calibration". Only check jobs with a check set are evaluated.
    purpose: str
    check_set_id: int | None
    recalibration_id: int | None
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


class RecalibrationCreate(Strict):
    robot_id: BodyId
    n_configurations: int | None = Field(
        None, ge=10, le=200, description="configurations over the five positions (default: robot's)"
    )


class MountIn(Strict):
    position: int = Field(ge=1, le=5, description="the fixture position the device is now at")


class ReasonIn(Strict):
    reason: str = Field(min_length=1, max_length=1000)


class RecalibrationProgress(ORM):
    positions_done: int
    positions_total: int
    readings: int
    readings_expected: int


class RecalibrationOut(ORM):
    id: int
    cell_id: int
    robot_id: int
    state: str
    n_configurations: int
    position_order: list[int]
    step: int
    current_position: int | None
    next_action: str
    progress: RecalibrationProgress
    session_id: int | None
    candidate_version_id: int | None
    previous_version_id: int | None
    validation: dict[str, Any] | None
    estimated_cell_time_min: float | None
    alarm_id: int | None
    reason: str | None
    failure_reason: str | None
    created_at: dt.datetime
    updated_at: dt.datetime
    finished_at: dt.datetime | None
