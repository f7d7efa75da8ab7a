"""Adaptive recalibration: measure until the predicted TCP error reaches a target.

A recalibration does not need a fixed count: the predicted error over the task volume
(:mod:`multical.planning.taskspace`) falls with every configuration and flattens where the
per-mounting datum errors dominate. :func:`next_batch` is a pure function of what has been
measured so far, so a service can persist that state and call it after every batch:

1. If the prediction already meets the target, or the budget is spent: done.
2. Otherwise plan greedily (I-optimal, from the measured set) among the configurations of the
   position still mounted and of the positions not yet visited, until the prediction meets
   the target or the budget is spent.
3. If the plan has configurations at the mounted position, measure those next (no switch);
   else switch to the first position of ``position_order`` that the plan uses. A position the
   plan never uses is skipped.

``noise_scale`` (>= 1) scales every noise source: after each batch the caller may set it from
the weighted identification's chi-square (``sqrt(rss / dof)``), so a cell noisier than its
noise model measures more. It is never taken below 1: the device's specification is the
floor of what the prediction assumes.

The stopping target: by default the robot's warning level divided by
``WARNING_TARGET_FACTOR`` (the calibrated model's own error should leave the check's room for
drift), or a value the operator sets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from multical.identify.prediction import PredictedAccuracy
from multical.planning.taskspace import TaskDesign, greedy_path, predict_accuracy

WARNING_TARGET_FACTOR = 5.0
"""Default target = warning level / this: a check after the recalibration then starts at a
fifth of the warning level, leaving four fifths for drift (a 0.30 mm warning: 0.06 mm)."""


@dataclass(frozen=True)
class Step:
    """What to do next.

    done : stop measuring (``reason`` says why); position : 0-based mounting to measure at
    (None when done); rows : (k,) pool rows to measure there, in pool order;
    predicted_now : the prediction with what is measured; predicted_after_mm : the planned
    rows' predicted mean after this batch and after the whole remaining plan;
    remaining_positions : the positions the remaining plan still visits, in order.
    """

    done: bool
    reason: str
    position: int | None
    rows: NDArray[np.int64]
    predicted_now: PredictedAccuracy | None
    predicted_after_mm: tuple[float, float] | None
    remaining_positions: list[int] = field(default_factory=list)


def target_from_warning(warning_level_mm: float, factor: float = WARNING_TARGET_FACTOR) -> float:
    """The default stopping target (module doc), mm."""
    if not warning_level_mm > 0 or not factor >= 1:
        raise ValueError(
            f"warning_level_mm {warning_level_mm} and factor {factor}: expected > 0 and >= 1"
        )
    return warning_level_mm / factor


def _scaled_prediction(d: TaskDesign, rows: NDArray[np.int64], scale: float) -> PredictedAccuracy:
    p = predict_accuracy(d, rows)
    if scale == 1.0:
        return p
    return PredictedAccuracy(
        p.mean_mm * scale,
        p.p95_mm * scale,
        p.rms_mm * scale,
        p.robot_mean_p10_mm * scale,
        p.robot_mean_median_mm * scale,
        p.robot_mean_p90_mm * scale,
        p.n_task,
    )


def next_batch(
    d: TaskDesign,
    measured: NDArray[np.int64],
    *,
    target_mean_mm: float,
    budget: int,
    position_order: list[int],
    mounted: int | None,
    visited: set[int],
    noise_scale: float = 1.0,
    min_positions: int = 3,
) -> Step:
    """The next batch of an adaptive recalibration (module doc).

    measured : pool rows measured so far; target_mean_mm : stop when the predicted mean TCP
    error over the task volume is at most this, mm; budget : at most this many configurations
    in all; position_order : 0-based positions in the cell-time-optimal order; mounted : the
    position the device is at now (None: not mounted yet); visited : positions already left
    behind (never returned to); min_positions : the identification's minimum (the device pose
    is only partly separable from fewer).
    """
    if not target_mean_mm > 0:
        raise ValueError(f"target_mean_mm is {target_mean_mm}; expected a value > 0, mm")
    if budget < 1:
        raise ValueError(f"budget is {budget}; expected at least 1 configuration")
    scale = max(1.0, float(noise_scale))
    measured = np.asarray(measured, dtype=np.int64)
    used = set(np.unique(d.position_index[measured]).tolist()) if len(measured) else set()
    now = _scaled_prediction(d, measured, scale) if len(measured) else None
    enough_positions = len(used) >= min_positions
    if now is not None and enough_positions and now.mean_mm <= target_mean_mm:
        return Step(True, "target reached", None, measured[:0], now, None)
    if len(measured) >= budget:
        return Step(True, "budget spent", None, measured[:0], now, None)
    open_positions = {p for p in position_order if p not in visited}
    allowed = np.isin(d.position_index, sorted(open_positions))
    order, _ = greedy_path(
        d,
        budget - len(measured),
        target_mean_mm=target_mean_mm,
        noise_scale=scale,
        start=measured,
        allowed=allowed,
    )
    planned_pos = d.position_index[order]
    missing = max(0, min_positions - len(used))
    if missing and len(set(planned_pos.tolist()) - used) < missing:
        # the target alone would leave too few positions: add each unused open position's
        # best configuration so the device pose stays separable
        for p in position_order:
            if p in open_positions and p not in used and p not in set(planned_pos.tolist()):
                extra, _ = greedy_path(
                    d, 1, start=np.r_[measured, order], allowed=d.position_index == p
                )
                order = np.r_[order, extra].astype(np.int64)
                planned_pos = d.position_index[order]
                if len(set(planned_pos.tolist()) - used) >= missing:
                    break
    if not len(order):
        return Step(
            True,
            "no open position's configuration lowers the prediction",
            None,
            measured[:0],
            now,
            None,
        )
    remaining = [p for p in position_order if p in set(planned_pos.tolist())]
    position = mounted if mounted is not None and mounted in remaining else remaining[0]
    rows = np.sort(order[planned_pos == position])
    after_batch = _scaled_prediction(d, np.r_[measured, rows], scale).mean_mm
    after_all = _scaled_prediction(d, np.r_[measured, order], scale).mean_mm
    return Step(False, "measure", position, rows, now, (after_batch, after_all), remaining)
