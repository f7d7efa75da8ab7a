"""Closed-loop alignment of the ball to the datum point using the sensor readings.

The paper's procedure (supplementary Section 4): the robot brings the ball near the datum with
its nominal model, then corrects with what the three sensors read until the readings are small.
The controller knows only the nominal model and the device's axes; each correction is the
minimum-norm joint step (nominal position Jacobian, damped) that cancels the reading. The true
ball (geometry, compliance, rod sag) and noisy readings close the loop, so the recorded
configurations are those a real robot would reach, and the recorded readings are small.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from multical.kinematics.mdh import THETA, tcp_jacobian
from multical.simulate.robot import VirtualRobot

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Alignment:
    """Settings of the alignment loop.

    tolerance_mm : stop correcting a configuration once every reading is within this (the
        default, 20 um, is ~7 sigma of the 3 um sensors: a tighter one chases the noise);
    max_iterations : corrections per configuration at most;
    damping_mm : damping of the least-squares joint step (keeps steps bounded near singularity).
    """

    tolerance_mm: float = 0.02
    max_iterations: int = 10
    damping_mm: float = 1.0

    def __post_init__(self) -> None:
        if self.tolerance_mm <= 0 or self.max_iterations < 1:
            raise ValueError(
                "alignment: tolerance_mm must be > 0 and max_iterations >= 1, got "
                f"{self.tolerance_mm} and {self.max_iterations}"
            )


@dataclass(frozen=True)
class AlignmentResult:
    """q_rad : (n, N) motor angles reached; reading_W_mm : (n, 3) the last sensor readings
    (ball minus the actual datum, along W's axes, with noise), mm; iterations : (n,) corrections
    taken; converged : (n,) True where the last reading met the tolerance."""

    q_rad: Array
    reading_W_mm: Array
    iterations: NDArray[np.int64]
    converged: NDArray[np.bool_]


def align_to_datum(
    virtual: VirtualRobot,
    q_start_rad: Array,
    datum_base_mm: Array,
    R_base_W: Array,
    sensor_sd_mm: float,
    rng: np.random.Generator,
    alignment: Alignment | None = None,
) -> AlignmentResult:
    """Drive the true ball onto the actual datum with sensor feedback, batched over readings.

    q_start_rad : (n, N) motor angles from the nominal model, rad; datum_base_mm : (n, 3) the
    actual datum (where the sensors read zero) of each reading in the base frame, mm;
    R_base_W : (3, 3) the device's axes in the base frame; sensor_sd_mm : reading noise, mm.
    """
    opt = alignment or Alignment()
    q = np.array(q_start_rad, dtype=float, copy=True)
    n = q.shape[0]
    datum = np.broadcast_to(np.asarray(datum_base_mm, dtype=float), (n, 3))
    R = np.asarray(R_base_W, dtype=float)
    iterations = np.zeros(n, dtype=np.int64)
    nominal = virtual.nominal_tcp_mdh
    lam2 = opt.damping_mm**2

    def read(qq: Array, rows: NDArray[np.int64]) -> Array:
        d = (virtual.ball_base_mm(qq) - datum[rows]) @ R
        return d + rng.normal(0.0, sensor_sd_mm, d.shape) if sensor_sd_mm > 0 else d

    rows = np.arange(n)
    reading = read(q, rows)
    active = np.max(np.abs(reading), axis=1) > opt.tolerance_mm
    for _ in range(opt.max_iterations):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        _, J = tcp_jacobian(nominal, q[idx])
        Jq = J[:, :, THETA::5]  # (m, 3, N) position Jacobian of the nominal model
        step_base = -(reading[idx] @ R.T)  # cancel the reading, in the base frame
        JJt = Jq @ np.swapaxes(Jq, 1, 2) + lam2 * np.eye(3)
        q[idx] += (np.swapaxes(Jq, 1, 2) @ np.linalg.solve(JJt, step_base[..., None]))[..., 0]
        iterations[idx] += 1
        reading[idx] = read(q[idx], idx)
        active[idx] = np.max(np.abs(reading[idx]), axis=1) > opt.tolerance_mm
    return AlignmentResult(q, reading, iterations, ~active)
