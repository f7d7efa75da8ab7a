"""Jobs on the wire."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any

from pydantic import Field, model_validator

from app.models.jobs import JobKind, JobPurpose, JobState
from app.schemas import ORM, BodyId, JointDeg, Strict

Joints = Annotated[list[JointDeg], Field(min_length=1, max_length=12)]


class TargetIn(Strict):
    joints_deg: Joints
    position: int | None = Field(None, ge=1, le=5, description="default: the job's position")
    via_joints_deg: list[Joints] = Field(
        default_factory=list,
        max_length=8,
        description="joint waypoints (deg) from the previous target's approach point (home "
        "for the first): route around the device (docs/gateway.md, Moving to a target)",
    )
    approach_joints_deg: Joints | None = Field(
        None,
        description="the retreat point (deg) on the rod's end axis the target is approached "
        "from linearly; omitted: the robot moves to joints_deg directly (the plan's "
        "targets carry one: take them from a multical.plan/1 file)",
    )

    @model_validator(mode="after")
    def _same_joints(self) -> TargetIn:
        n = len(self.joints_deg)
        for name, q in [("approach_joints_deg", self.approach_joints_deg)] + [
            (f"via_joints_deg[{i}]", v) for i, v in enumerate(self.via_joints_deg)
        ]:
            if q is not None and len(q) != n:
                raise ValueError(f"{name} has {len(q)} joints; give {n}, as joints_deg has")
        return self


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
    via_joints_deg: list[list[float]] | None = None
    approach_joints_deg: list[float] | None = None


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
