"""The 3D view's error map: the same quantity, units and scale as the page around it.

- When the session shown is a validated recalibration's (the job page): each validation
  target's absolute TCP error under the candidate parameters, ``errors_after_mm`` of the
  recalibration's validation, the numbers behind the page's "Errors after calibration".
- Otherwise (the robot page): each target's robot drift at the latest evaluated check,
  ``tcp_error_mm`` of its evaluation (the change of the TCP error since the baseline, with the
  device's move removed), the numbers behind the robot page's drift trend and "TCP error max".

Both are coloured on the robot's own thresholds: green below the warning level, amber up to
the alarm level, red at or above it. Points and vectors are in the base frame, mm.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import CheckResult, Job, ParameterVersion, Recalibration, Robot
from app.monitoring.service import job_readings
from multical.identify import load_result
from multical.kinematics.transforms import apply_T

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class ErrorMap:
    """points_mm : (m, 3) measured ball centres, base frame, mm; vectors_mm : (m, 3) the error
    at each (model minus measured for a validation, the robot's part of the deviation for a
    check), base frame, mm; error_mm : (m,) the value coloured, mm; quantity : what it is, for
    the legend; warning_mm, alarm_mm : the robot's levels (marked on the colour scale);
    numbers : (label, mm) the page's own numbers for the same measurement (the robot page's
    check row, the job page's errors after calibration), shown in the view's table;
    device_vector_mm : (3,) a check's device translation in the base frame, mm, drawn at
    the device (None: not a check, or a baseline)."""

    points_mm: F64
    vectors_mm: F64
    error_mm: F64
    quantity: str
    warning_mm: float
    alarm_mm: float
    numbers: tuple[tuple[str, float | None], ...] = ()
    device_vector_mm: F64 | None = None


NO_FIXTURE = "no fixture recorded for this cell: no measured points to place"


def _empty(robot: Robot, quantity: str) -> ErrorMap:
    z = np.zeros((0, 3))
    return ErrorMap(z, z, np.zeros(0), quantity, robot.warning_level_mm, robot.alarm_level_mm)


def _home_W(positions_W_mm: F64, position: int | None) -> F64:
    index = min(max(int(position or 1), 1), len(positions_W_mm)) - 1
    return np.asarray(positions_W_mm[index], dtype=float)


def validation_map(
    db: Session, robot: Robot, recal: Recalibration, positions_W_mm: F64
) -> ErrorMap | None:
    """The candidate's errors at the validation targets (None: not validated yet)."""
    if not len(positions_W_mm):
        return _empty(robot, NO_FIXTURE)
    v = recal.validation or {}
    errors = v.get("errors_after_mm")
    job = db.get(Job, v["job_id"]) if v.get("job_id") else None
    version = db.get(ParameterVersion, recal.candidate_version_id or -1)
    if errors is None or job is None or version is None:
        return None
    q_deg, d_mm = job_readings(db, job)
    if len(q_deg) != len(errors):
        return None
    result = load_result(version.result)
    p_W = _home_W(positions_W_mm, job.position) + d_mm
    measured = apply_T(result.T_base_W, p_W)
    vectors = result.model_tcp_mm(np.deg2rad(q_deg)) - measured
    quantity = (
        f"absolute TCP error of the candidate parameters at the {len(errors)} validation "
        f"targets of recalibration {recal.id} (the job page's errors after calibration)"
    )
    e = np.asarray(errors, dtype=float)
    rms = v.get("after_rms_mm", float(np.sqrt(np.mean(e**2))) if len(e) else None)
    numbers = (
        ("errors after calibration: RMS", rms),
        (
            "errors after calibration: max",
            v.get("after_max_mm", float(e.max()) if len(e) else None),
        ),
    )
    return ErrorMap(
        measured, vectors, e, quantity, robot.warning_level_mm, robot.alarm_level_mm, numbers,
    )  # fmt: skip


def check_map(db: Session, robot: Robot, T_base_W: F64, positions_W_mm: F64) -> ErrorMap:
    """The robot drift per target at the robot's latest evaluated check."""
    if not len(positions_W_mm):
        return _empty(robot, NO_FIXTURE)
    found = db.scalar(
        select(CheckResult)
        .where(CheckResult.robot_id == robot.id, CheckResult.is_baseline.is_(False))
        .order_by(CheckResult.id.desc())
        .limit(1)
    )
    if found is None or "tcp_error_mm" not in found.evaluation:
        return _empty(robot, "robot drift per target: no check evaluated yet")
    job = db.get(Job, found.job_id)
    assert job is not None
    _, d_mm = job_readings(db, job)
    error = np.asarray(found.evaluation["tcp_error_mm"], dtype=float)
    deviation_W = np.asarray(found.evaluation.get("robot_deviation_mm") or [], dtype=float)
    if len(d_mm) != len(error) or deviation_W.shape != (len(error), 3):
        return _empty(robot, f"robot drift per target: check {found.id} has no per-target data")
    measured = apply_T(T_base_W, _home_W(positions_W_mm, job.position) + d_mm)
    quantity = (
        f"robot drift at each of the {len(error)} targets of the latest check ({found.id}): "
        "the change of the TCP error since the baseline (the robot page's drift)"
    )
    at = found.measured_at.astimezone(dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
    numbers = (
        (f"check {found.id} ({at}): robot drift", found.robot_drift_mm),
        (f"check {found.id}: TCP error max", found.tcp_error_max_mm),
        (f"check {found.id}: device offset", found.device_offset_mm),
    )
    t_W = np.asarray(found.evaluation.get("device_translation_mm") or [], dtype=float)
    device = t_W @ T_base_W[:3, :3].T if t_W.shape == (3,) else None
    return ErrorMap(
        measured, deviation_W @ T_base_W[:3, :3].T, error, quantity,
        robot.warning_level_mm, robot.alarm_level_mm, numbers, device,
    )  # fmt: skip
