"""An adaptive recalibration in simulation: :func:`multical.planning.adaptive.next_batch`
driven against a simulated robot, batch by batch, as the service drives it against a cell.

Every pool configuration's reading is drawn once up front (one datum error per mounting,
shared by all its readings, as one mounting of the device is), and measuring a batch takes
those rows, so the batches of one position see the same mounting. After each batch with
readings from at least three positions the weighted identification runs; its chi-square
sets the noise scale of the prediction (never below 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from multical.identify.calibrate import calibrate
from multical.identify.result import CalibrationResult
from multical.measurement.session import Session
from multical.planning.adaptive import next_batch, noise_scale_of
from multical.planning.pool import Pool
from multical.planning.taskspace import DeviceNoise, TaskDesign

Array = NDArray[np.float64]


@dataclass
class AdaptiveRun:
    """rows : measured pool rows in measuring order; positions : 0-based mountings in visit
    order; history : (n measured, predicted mean mm) after each batch; reason : why it
    stopped; result : the final weighted identification; noise_scale : the last chi-square
    scale used."""

    rows: list[int] = field(default_factory=list)
    positions: list[int] = field(default_factory=list)
    history: list[tuple[int, float]] = field(default_factory=list)
    reason: str = ""
    result: CalibrationResult | None = None
    noise_scale: float = 1.0


def subset(session: Session, rows: NDArray[np.int64]) -> Session:
    """The readings ``rows`` of a session (same robot, rod and fixture)."""
    return Session(
        session.robot,
        session.rod,
        session.fixture_positions_W_mm,
        session.position_index[rows],
        session.joints_rad[rows],
        session.displacement_mm[rows],
    )


def run_adaptive(
    design: TaskDesign,
    pool: Pool,
    pool_session: Session,
    *,
    target_mean_mm: float,
    budget: int,
    position_order: list[int],
    noise: DeviceNoise | None = None,
    min_positions: int = 3,
) -> AdaptiveRun:
    """Measure batch by batch until the prediction meets the target (module doc).

    pool_session : one simulated reading of every pool row (rows in pool order)."""
    if pool_session.n_readings != len(pool):
        raise ValueError(
            f"pool_session has {pool_session.n_readings} readings; expected one per pool row "
            f"({len(pool)})"
        )
    model = (noise or DeviceNoise()).noise_model()
    run = AdaptiveRun()
    visited: set[int] = set()
    mounted: int | None = None
    for _ in range(budget + len(position_order) + 1):
        step = next_batch(
            design,
            np.asarray(run.rows, dtype=np.int64),
            target_mean_mm=target_mean_mm,
            budget=budget,
            position_order=position_order,
            mounted=mounted,
            visited=visited,
            noise_scale=run.noise_scale,
            min_positions=min_positions,
        )
        if step.done:
            run.reason = step.reason
            break
        assert step.position is not None
        if mounted is not None and step.position != mounted:
            visited.add(mounted)
        if step.position != mounted:
            run.positions.append(step.position)
        mounted = step.position
        run.rows.extend(int(r) for r in step.rows)
        rows = np.asarray(run.rows, dtype=np.int64)
        if len(set(run.positions)) >= min_positions:
            run.result = calibrate(subset(pool_session, rows), noise=model)
            run.noise_scale = noise_scale_of(run.result)
        assert step.predicted_after_mm is not None
        run.history.append((len(rows), step.predicted_after_mm[0]))
    rows = np.asarray(run.rows, dtype=np.int64)
    if run.result is None or len(run.result.residual_mm) != len(rows):
        run.result = calibrate(subset(pool_session, rows), noise=model)
    return run
