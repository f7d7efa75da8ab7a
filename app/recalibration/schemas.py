"""Recalibrations on the wire."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import Field

from app.models.jobs import RecalibrationState
from app.robots.schemas import VerdictOut
from app.schemas import ORM, BodyId, Strict


class RecalibrationCreate(Strict):
    robot_id: BodyId
    n_configurations: int | None = Field(
        None,
        ge=10,
        le=200,
        description="configurations over the five positions (default: robot's); with the "
        "adaptive policy the budget: at most this many",
    )
    policy: Literal["fixed", "adaptive"] = Field(
        "fixed",
        description="fixed: the DETMAX plan of n_configurations; adaptive: batches until the "
        "predicted mean TCP error over the workspace reaches target_mm (or the budget)",
    )
    target_mm: float | None = Field(
        None,
        gt=0,
        le=5,
        description="adaptive: the predicted mean TCP error to stop at, mm (default: the "
        "robot's warning level / 5)",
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


class AdaptiveBatchOut(ORM):
    """The prediction after one measured batch (with everything measured up to it)."""

    batch: int
    position: int = Field(description="where the batch was measured (1-based)")
    n_configurations: int = Field(description="configurations measured so far")
    positions_used: int
    predicted_mean_mm: float = Field(description="predicted mean TCP error over the workspace")
    predicted_p95_mm: float
    one_calibration_p90_mm: float = Field(
        description="90th percentile of one calibration's mean error (the spread to expect)"
    )
    noise_scale: float = Field(description="chi-square scale of the noise model (>= 1)")
    residual_rms_mm: float | None = Field(description="identification residual (3+ positions)")


class AdaptiveOut(ORM):
    target_mm: float
    target_source: str
    budget: int = Field(description="at most this many configurations")
    batches_planned: int
    configurations_planned: int
    history: list[AdaptiveBatchOut]
    stopped: bool
    stop_reason: str | None
    target_reached: bool | None = Field(description="once stopped: did the prediction reach it")
    outcome: str | None = Field(description="the stop in plain words")


class LearnedTimeOut(ORM):
    """The cell's real per-configuration time, learned from its past calibration jobs."""

    per_configuration_s: float = Field(description="median interval between readings")
    p10_p90_s: list[float]
    intervals: int
    jobs: int
    model_per_configuration_s: float = Field(description="the time model's, for this plan")
    ratio_to_model: float
    estimated_cell_time_min: float = Field(description="this plan at the learned time")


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
    mount_waiting: str | None = Field(
        None,
        description="awaiting a mount: why it waits (the cell is not stopped for it yet; "
        "confirm-mount answers 409 until it is); null when the device may be mounted",
    )
    busy: bool = Field(description="the service is working (planning, solving, validating)")
    progress: RecalibrationProgress
    session_id: int | None
    candidate_version_id: int | None
    previous_version_id: int | None
    validation: dict[str, Any] | None
    verdict: VerdictOut | None = Field(description="once the candidate is validated")
    estimated_cell_time_min: float | None
    learned_time: LearnedTimeOut | None = Field(
        description="the cell's measured time per configuration (after its first calibration)"
    )
    policy: Literal["fixed", "adaptive"]
    adaptive: AdaptiveOut | None = Field(description="the adaptive policy's progress")
    alarm_id: int | None = Field(description="the alarm that proposed this recalibration")
    reason: str | None
    failure_reason: str | None
    decided_by: str | None = Field(description="who approved or rejected it")
    override_reason: str | None = Field(description="an admin's reason to approve a failure")
    created_at: dt.datetime
    updated_at: dt.datetime
    finished_at: dt.datetime | None
