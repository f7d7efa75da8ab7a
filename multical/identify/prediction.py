"""Predicted accuracy: the TCP error a calibration leaves over a task volume.

From the covariance of the identified MDH errors (``cov_e``, the result's standard errors and
correlations, or a plan's inverse information matrix) the TCP error at task configuration t
is ``J_t e`` with ``e ~ N(0, cov_e)``. The paper's validation registers the predictions
rigidly onto the measured points before it takes the distances, so, where the task volume says
so, the six rigid motions of the task points are projected out of the stacked (3T,) error.
The distribution is sampled (``PREDICTION_SAMPLES`` draws, fixed seed): each draw is one
possible calibration outcome, so a draw's mean distance over the task points is what one
robot's validation would report, and the spread of those means is the spread to expect
between robots (or between recalibrations of one robot).

Everything here is in the scaled units of :mod:`multical.identify.design` (TCP mm per mm of
parameter, angles as arc length at 1 m) or in mm; a result's covariance is converted with
``physical_scale``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from multical.identify.parameters import physical_scale
from multical.kinematics.mdh import tcp_jacobian

Array = NDArray[np.float64]

PREDICTION_SAMPLES = 512
"""Parameter draws for the predicted error distribution (fixed seed)."""
WORKSPACE_TASK_COUNT = 200
"""Configurations of the default task volume (the whole workspace)."""


def rigid_motion_basis(p_mm: Array) -> Array:
    """(3T, 6) orthonormal basis of the rigid motions of the points p_mm (T, 3), mm: the stacked
    displacement ``omega x c + v`` (c about the points' centroid) for unit omega and v."""
    c = p_mm - p_mm.mean(axis=0)
    T = len(p_mm)
    B = np.zeros((T, 3, 6))
    B[:, :, 3:] = np.eye(3)
    B[:, 1, 0], B[:, 2, 0] = c[:, 2], -c[:, 1]  # e_x x c
    B[:, 0, 1], B[:, 2, 1] = -c[:, 2], c[:, 0]  # e_y x c
    B[:, 0, 2], B[:, 1, 2] = c[:, 1], -c[:, 0]  # e_z x c
    Qb, _ = np.linalg.qr(B.reshape(3 * T, 6))
    return np.asarray(Qb)


@dataclass(frozen=True)
class TaskVolume:
    """Where the accuracy matters.

    q_rad : (T, N) task configurations, rad; register : score the TCP error after a rigid
    registration (the paper's validation) rather than in the base frame; source : what the
    configurations are (``workspace``, ``box``, ``targets``).
    """

    q_rad: Array
    register: bool = True
    source: str = "workspace"

    @classmethod
    def workspace(
        cls,
        joint_limits_rad: Array,
        tcp_mdh: Array,
        count: int = WORKSPACE_TASK_COUNT,
        seed: int = 0,
        floor_z_mm: float = -150.0,
    ) -> TaskVolume:
        """``count`` random configurations over the joint ranges (at most +-180 deg) with the
        TCP above a floor: the distribution of the paper's whole-workspace validation."""
        return cls(_sample(joint_limits_rad, tcp_mdh, count, seed, floor_z_mm, None))

    @classmethod
    def box(
        cls,
        joint_limits_rad: Array,
        tcp_mdh: Array,
        lo_mm: Array,
        hi_mm: Array,
        count: int = WORKSPACE_TASK_COUNT,
        seed: int = 0,
    ) -> TaskVolume:
        """Configurations whose TCP lies in the base-frame box [lo_mm, hi_mm] (3,), mm."""
        lo, hi = np.asarray(lo_mm, float), np.asarray(hi_mm, float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(hi > lo):
            raise ValueError(
                f"task box: lo_mm {lo.tolist()} and hi_mm {hi.tolist()} must be 3 values "
                "each, with hi > lo on every axis"
            )
        q = _sample(joint_limits_rad, tcp_mdh, count, seed, -np.inf, (lo, hi))
        return cls(q, True, "box")

    @classmethod
    def targets(cls, q_rad: Array) -> TaskVolume:
        """The robot program's own targets (T, N), rad."""
        q = np.atleast_2d(np.asarray(q_rad, float))
        if len(q) < 3 or not np.all(np.isfinite(q)):
            raise ValueError(
                f"task targets: {len(q)} configurations; give at least 3 rows of finite angles"
            )
        return cls(q, True, "targets")


def _sample(
    limits_rad: Array,
    mdh: Array,
    count: int,
    seed: int,
    floor_z_mm: float,
    box: tuple[Array, Array] | None,
) -> Array:
    rng = np.random.default_rng([seed, 7])
    lo = np.maximum(limits_rad[:, 0], -np.pi)
    hi = np.minimum(limits_rad[:, 1], np.pi)
    out: list[Array] = []
    for _ in range(200):
        q = rng.uniform(lo, hi, (max(4 * count, 256), len(lo)))
        p = tcp_jacobian(mdh, q)[0]
        ok = p[:, 2] > floor_z_mm
        if box is not None:
            ok &= np.all((p >= box[0]) & (p <= box[1]), axis=1)
        out.extend(q[ok])
        if len(out) >= count:
            return np.array(out[:count])
    raise ValueError(
        f"task volume: found only {len(out)} of {count} configurations with the TCP inside; "
        "enlarge the box or check that the robot reaches it"
    )


def task_jacobian(tcp_mdh: Array, task: TaskVolume, flat_mask: NDArray[np.bool_]) -> Array:
    """(T, 3, k) TCP Jacobian over the task configurations by the k selected errors
    (flat_mask (5N,)), in the scaled units, rigid motions projected out when ``task.register``."""
    p, J = tcp_jacobian(tcp_mdh, task.q_rad)
    Js = J[:, :, flat_mask] / physical_scale(flat_mask, with_pose=False)
    if not task.register:
        return np.asarray(Js)
    T, _, k = Js.shape
    B = rigid_motion_basis(p)
    flat = Js.reshape(3 * T, k)
    flat = flat - B @ (B.T @ flat)
    return np.asarray(flat.reshape(T, 3, k))


@dataclass(frozen=True)
class PredictedAccuracy:
    """Predicted TCP distance error over the task volume after the calibration, mm (after a
    rigid registration when the task volume says so).

    mean_mm, p95_mm, rms_mm : over the task points and the parameter uncertainty;
    robot_mean_p10_mm, robot_mean_median_mm, robot_mean_p90_mm : the spread of one
    calibration's mean error (what one validation reports); n_task : task configurations.
    """

    mean_mm: float
    p95_mm: float
    rms_mm: float
    robot_mean_p10_mm: float
    robot_mean_median_mm: float
    robot_mean_p90_mm: float
    n_task: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "mean_mm": self.mean_mm,
            "p95_mm": self.p95_mm,
            "rms_mm": self.rms_mm,
            "one_calibration_mean_mm": {
                "p10": self.robot_mean_p10_mm,
                "median": self.robot_mean_median_mm,
                "p90": self.robot_mean_p90_mm,
            },
            "n_task_configurations": self.n_task,
        }


def predict_from_covariance(QJ: Array, cov_e: Array, seed: int = 0) -> PredictedAccuracy:
    """The error distribution over the task points for errors ~ N(0, cov_e).

    QJ : (T, 3, k) registered task Jacobian; cov_e : (k, k) in the same (scaled) units."""
    k = QJ.shape[-1]
    c = 0.5 * (cov_e + cov_e.T)
    if c.shape != (k, k) or not np.all(np.isfinite(c)):
        raise ValueError(f"cov_e has shape {c.shape} or non-finite values; expected ({k}, {k})")
    w, V = np.linalg.eigh(c)
    Lc = V * np.sqrt(np.clip(w, 0.0, None))
    z = np.random.default_rng(seed).standard_normal((PREDICTION_SAMPLES, k)) @ Lc.T
    dist = np.linalg.norm(np.einsum("tak,sk->sta", QJ, z), axis=-1)  # (S, T)
    per_draw = dist.mean(axis=1)
    msq = float(np.einsum("tak,kl,tal->", QJ, c, QJ)) / len(QJ)
    p10, med, p90 = np.quantile(per_draw, [0.1, 0.5, 0.9])
    return PredictedAccuracy(
        float(dist.mean()),
        float(np.quantile(dist, 0.95)),
        float(np.sqrt(max(msq, 0.0))),
        float(p10),
        float(med),
        float(p90),
        len(QJ),
    )
