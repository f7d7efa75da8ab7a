"""Recalibrations on the wire."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import Field

from app.models.jobs import RecalibrationState
from app.robots.schemas import VerdictOut
from app.schemas import ORM, BodyId, Strict


class RecalibrationCreate(Strict):
    robot_id: BodyId
    n_configurations: int | None = Field(
        None, ge=10, le=200, description="configurations over the five positions (default: robot's)"
    )


class MountIn(Strict):
    position: int = Field(ge=1, le=5, description="the fixture position the device is now at")


class ReasonIn(Strict):
    reason: str = Field(min_length=1, max_length=1000)


class ApproveIn(Strict):
    """No body (or ``override: false``) approves a candidate that passed its validation. A
    failed one needs an admin, ``override: true`` and a written ``reason`` (audited)."""

    override: bool = False
    reason: str | None = Field(None, max_length=1000)


class RecalibrationProgress(ORM):
    positions_done: int
    positions_total: int
    readings: int
    readings_expected: int


class RecalibrationOut(ORM):
    id: int
    cell_id: int
    robot_id: int
    state: RecalibrationState
    n_configurations: int
    position_order: list[int]
    step: int
    current_position: int | None
    next_action: str
    busy: bool = Field(description="the service is working (planning, solving, validating)")
    progress: RecalibrationProgress
    session_id: int | None
    candidate_version_id: int | None
    previous_version_id: int | None
    validation: dict[str, Any] | None
    verdict: VerdictOut | None = Field(description="once the candidate is validated")
    estimated_cell_time_min: float | None
    alarm_id: int | None = Field(description="the alarm that proposed this recalibration")
    reason: str | None
    failure_reason: str | None
    decided_by: str | None = Field(description="who approved or rejected it")
    override_reason: str | None = Field(description="an admin's reason to approve a failure")
    created_at: dt.datetime
    updated_at: dt.datetime
    finished_at: dt.datetime | None
