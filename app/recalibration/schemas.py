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
    solve_steps_done: int | None = Field(
        None,
        description="while solving a point-constraint session: the cross-validation's steps "
        "done (one setting scored on one seed's folds); None otherwise",
    )
    solve_steps_total: int | None = Field(None, description="its steps in all")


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
    kind: Literal["recalibration", "rollback"] = Field(
        description="recalibration: the five positions; rollback: a superseded version's "
        "fresh validation check before it is active again"
    )
    source: Literal["device", "tracker", "constraints"] = Field(
        "device",
        description="device: measured by the MultiCal device at the positions; tracker: "
        "identified from an uploaded tracker session, constraints: from an uploaded "
        "point-constraint session, both validated on their held-out readings",
    )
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
    busy_since: dt.datetime | None = Field(
        description="while busy: when the current step began (its state_since, the plant's clock)"
    )
    busy_for_s: float | None = Field(
        description="while busy: how long the current step has taken, s, by the service's "
        "(plant) clock at this answer"
    )
    state_since: dt.datetime = Field(
        description="when it entered its current state (the plant's clock); updated_at moves "
        "with any write"
    )
    progress: RecalibrationProgress
    session_id: int | None
    candidate_version_id: int | None
    candidate_version: int | None = Field(description="the candidate's number (v5) at its robot")
    previous_version_id: int | None
    previous_version: int | None = Field(description="the replaced version's number")
    validation: dict[str, Any] | None
    verdict: VerdictOut | None = Field(
        description="the current validation's recorded verdict (frozen: the levels and numbers "
        "it was judged on), once it ran"
    )
    verdicts: list[VerdictOut] = Field(
        description="every recorded verdict of this recalibration, oldest first (a new "
        "validation adds one; none is changed)"
    )
    ever_failed: bool = Field(description="a recorded verdict of it failed (even if approved)")
    levels_changed: str | None = Field(
        description="why the robot's levels now differ from the verdict's: approving needs "
        "a new validation (POST .../revalidate)"
    )
    warning_level_mm: float = Field(description="the robot's warning level now")
    alarm_level_mm: float = Field(description="the robot's alarm level now")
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


class DriftPeriodOut(ORM):
    """The robot's checks while one version was active (drift against that version's
    baseline)."""

    version: int = Field(description="the version active then (its number at the robot)")
    checks: int
    first_at: dt.datetime
    last_at: dt.datetime
    last_drift_mm: float = Field(description="the last check's robot drift, mm")
    max_drift_mm: float = Field(description="the largest robot drift of the period, mm")


class RollbackOut(ORM):
    """What a rollback to a version returns to: how old its validation is and how far the
    robot drifted since (the checks' robot drift, each against the baseline of the version
    active then), and whether it may be activated without a fresh check (never: a rollback
    is validated again at the home position, or an admin overrides with a reason)."""

    version_id: int
    version: int = Field(description="the version's number at its robot (v1)")
    status: str
    active_version: int | None = Field(description="the number of the version active now")
    validated_at: dt.datetime | None = Field(
        description="when its latest verdict was judged (else approved; None: unknown)"
    )
    validated_how: str = Field(description="what validated_at is")
    age_s: float | None = Field(description="the plant's time since validated_at, s")
    age: str = Field(description="age_s in words (hours, days)")
    checks_since: int
    drift_periods: list[DriftPeriodOut]
    drift_since_mm: float | None = Field(
        description="up to this far from the state it was validated in: the sum of each "
        "period's last robot drift, mm (None: no check since)"
    )
    summary: str
    needs_check: bool = Field(description="a fresh check is required before activation")
    open_rollback_id: int | None = Field(description="a rollback job already under way")
