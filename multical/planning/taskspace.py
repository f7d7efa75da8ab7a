"""Task-space optimal design: choose configurations for the TCP error an operator is judged by.

DETMAX maximises det M (O1), a property of the parameter estimate that is only loosely tied
to the accuracy a plant sees: the TCP error over the robot's working volume after the
calibration. This module selects configurations that minimise that error's predicted mean
square directly (an I-optimal design, "integrated variance" over a task volume).

The model (every quantity in the scaled units of :mod:`multical.identify.design`: TCP mm per
mm of parameter, angles as arc length at 1 m):

- Unknowns ``theta = [e (k MDH errors), x (6 W-pose increments), d (3 p datum offsets)]``.
  ``d_j`` is the actual datum of mounting position j minus its table value, in W, mm: the
  fast-lock repeatability and the fixture table's CMM error, one draw per mounting, shared by
  every reading there (``NoiseModel.datum_mm`` correlates readings the same way). Carrying it
  as an unknown with a Gaussian prior keeps the readings independent, so each configuration
  is a rank-3 update of the information matrix, as in DETMAX.
- A configuration j at position p(j) adds the whitened rows ``A_j = L_j^-1 [G_j, -R_base_W
  (columns of p(j))]``, where ``G_j`` (3, k + 6) are its design rows and ``L_j L_j^T =
  sensor^2 I + encoder^2 J_q J_q^T`` is its reading covariance (sensors and encoders).
- ``M(S) = P0 + sum_{j in S} A_j^T A_j``; the prior ``P0`` has ``1 / offset^2`` on the datum
  offsets and ``EPS`` (relative) elsewhere (so a partial set has an inverse).
- The task volume: configurations q_t (T of them). The TCP error there from a parameter error
  is ``J_t e``; the paper's validation registers predictions rigidly onto the measurement, so
  the rigid-motion part is projected out: ``Q`` projects the stacked (3T,) error off the six
  rigid motions of the task points. The weight ``W = (Q J)^T (Q J) / T`` on the error block.
- The criterion ``phi(S) = trace(W M(S)^-1)`` is the predicted mean square TCP error over the
  task volume, mm^2; ``sqrt(phi)`` its RMS. Adding a configuration g (whitened rows, 3 x P):

      phi(S + g) = phi(S) - trace((I_3 + g M^-1 g^T)^-1 g M^-1 W M^-1 g^T)

  (Woodbury), so one (n_pool, 3, P) x (P, P) product scores every candidate; removing one is
  the same with the signs turned.

The predicted accuracy of a set (mean, 95th percentile of the TCP distance error over the
task volume, :mod:`multical.identify.prediction`) samples the error block of ``M^-1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from multical.identify.design import design_jacobian
from multical.identify.noise import NoiseModel
from multical.identify.parameters import default_error_mask
from multical.identify.prediction import (
    PredictedAccuracy,
    TaskVolume,
    predict_from_covariance,
    task_jacobian,
)
from multical.kinematics.mdh import THETA, tcp_jacobian

Array = NDArray[np.float64]

EPS = 1e-9
"""Prior precision on the error and pose block, relative to the mean per-configuration
information: keeps ``M`` invertible for partial sets without biasing full ones (measured:
phi of a 30-configuration TX90 set changes by < 1e-6 relative between 1e-9 and 1e-12)."""
REFRESH_EVERY = 20
"""Woodbury updates between exact inversions of M (round-off)."""


@dataclass(frozen=True)
class TaskDesign:
    """The fixed problem of a task-space selection (never mutated by evaluation).

    A : (n_pool, 3, P) whitened rows of the pool's configurations, P = k + 6 + 3 p;
    prior : (P, P) prior information; W : (P, P) task weight (error block only), so
    ``trace(W M^-1)`` is the predicted mean square TCP error, mm^2; QJ : (T, 3, k) the
    task's registered TCP Jacobian (scaled); k : MDH errors; n_positions : p;
    position_index : (n_pool,) 0-based mounting of each pool row.
    """

    A: Array
    prior: Array
    W: Array
    QJ: Array
    k: int
    n_positions: int
    position_index: NDArray[np.int64]

    def information(self, idx: NDArray[np.int64]) -> Array:
        """M (P, P) of the pool rows idx."""
        Ai = self.A[np.asarray(idx, dtype=np.int64)].reshape(-1, self.A.shape[-1])
        return np.asarray(self.prior + Ai.T @ Ai)

    def phi(self, idx: NDArray[np.int64]) -> float:
        """Predicted mean square TCP error over the task volume, mm^2, of the set idx."""
        return float(np.trace(self.W @ _inv(self.information(idx))))

    def rms_mm(self, idx: NDArray[np.int64]) -> float:
        """Predicted RMS TCP error over the task volume, mm."""
        return float(np.sqrt(self.phi(idx)))


@dataclass(frozen=True)
class DeviceNoise:
    """What limits a MultiCal measurement, per axis, mm or rad (defaults: the paper's
    hardware, as ``multical.simulate.SimulationNoise.paper()``).

    sensor_mm : each displacement reading (3 um sensors); encoder_rad : each recorded joint
    angle (0.0005 deg: ~0.01 mm at the TCP); mounting_mm : the fast-lock repeatability, one
    draw per mounting (17.2 um mean 3D); table_mm : the CMM table's error of positions 2..p
    (20 um, 3D RMS); position 1 defines W, so it carries the mounting error only.
    """

    sensor_mm: float = 0.003
    encoder_rad: float = float(np.deg2rad(0.0005))
    mounting_mm: float = 0.0172 / float(np.sqrt(8.0 / np.pi))
    table_mm: float = 0.020 / float(np.sqrt(3.0))

    def offsets_mm(self, n_positions: int) -> Array:
        """(p,) per-axis standard deviation of each position's actual datum, mm."""
        out = np.full(n_positions, float(np.hypot(self.mounting_mm, self.table_mm)))
        out[0] = self.mounting_mm
        return out

    def noise_model(self) -> NoiseModel:
        """The weighted identification's noise model (one datum term for every position)."""
        return NoiseModel(
            self.sensor_mm, self.encoder_rad, float(np.hypot(self.mounting_mm, self.table_mm))
        )


def build_design(
    tcp_mdh: Array,
    q_pool_rad: Array,
    position_index: NDArray[np.int64],
    T_base_W: Array,
    task: TaskVolume,
    noise: DeviceNoise | None = None,
    *,
    n_positions: int | None = None,
    mask: NDArray[np.bool_] | None = None,
) -> TaskDesign:
    """The task-space design of a pool (module doc).

    tcp_mdh : (N, 5) nominal TCP model; q_pool_rad : (n_pool, N) pool joints, rad;
    position_index : (n_pool,) 0-based mounting; T_base_W : (4, 4) planned device pose, mm;
    task : where the accuracy matters; noise : the device's noise (default: the paper's);
    n_positions : mounting positions of the fixture (default: as many as the pool uses);
    mask : (5N,) MDH errors identified (default: the minimal set).
    """
    noise = noise or DeviceNoise()
    m = np.asarray(tcp_mdh, float)
    flat = default_error_mask(m).ravel() if mask is None else np.asarray(mask, bool).ravel()
    q = np.atleast_2d(np.asarray(q_pool_rad, float))
    pos = np.asarray(position_index, dtype=np.int64)
    P_pos = int(pos.max()) + 1 if n_positions is None else int(n_positions)
    T_bw = np.asarray(T_base_W, float)
    k = int(flat.sum())
    G = design_jacobian(m, q, t_base_W_mm=T_bw[:3, 3], mask=flat)  # (n, 3, k + 6) scaled
    n = len(q)
    P = k + 6 + 3 * P_pos
    rows = np.zeros((n, 3, P))
    rows[:, :, : k + 6] = G
    R = T_bw[:3, :3]
    for j in range(P_pos):
        rows[pos == j, :, k + 6 + 3 * j : k + 9 + 3 * j] = -R
    # reading covariance per configuration: sensors + encoders through the joint Jacobian
    _, J = tcp_jacobian(m, q)
    Jq = J.reshape(n, 3, -1, 5)[..., THETA]  # (n, 3, N) mm / rad
    C = noise.sensor_mm**2 * np.eye(3) + noise.encoder_rad**2 * Jq @ np.swapaxes(Jq, 1, 2)
    L = np.linalg.cholesky(C)
    A = np.linalg.solve(L, rows)  # L^-1 rows, batched
    # prior: datum offsets, then a vanishing ridge on the rest
    off_arr = noise.offsets_mm(P_pos)
    if np.any(off_arr <= 0):
        raise ValueError(
            "noise.mounting_mm: every mounting needs a datum standard deviation > 0 "
            "(the fast-lock repeatability, 0.011 mm per axis in the paper)"
        )
    scale = float(np.einsum("nap,nap->", A[:, :, : k + 6], A[:, :, : k + 6])) / n
    prior = np.zeros((P, P))
    prior[: k + 6, : k + 6] = EPS * scale * np.eye(k + 6)
    prior[k + 6 :, k + 6 :] = np.diag(np.repeat(1.0 / off_arr**2, 3))
    QJ = task_jacobian(m, task, flat)
    QJf = QJ.reshape(-1, k)
    W = np.zeros((P, P))
    W[:k, :k] = QJf.T @ QJf / len(QJ)
    return TaskDesign(A, prior, W, QJ, k, P_pos, pos)


def _inv(M: Array) -> Array:
    return np.asarray(np.linalg.inv(M))


def _scores(d: TaskDesign, Minv: Array, rows: Array, sign: float) -> Array:
    """phi change when each of rows (m, 3, P) is added (sign +1: negative values) or removed
    (sign -1: positive values)."""
    U = rows @ Minv  # (m, 3, P)
    H = U @ np.swapaxes(rows, 1, 2)  # g M^-1 g^T
    Cq = U @ d.W @ np.swapaxes(U, 1, 2)  # g M^-1 W M^-1 g^T
    core = np.eye(3) + sign * H
    return np.asarray(-sign * np.trace(np.linalg.solve(core, Cq), axis1=1, axis2=2))


def _woodbury(Minv: Array, g: Array, sign: float) -> Array:
    MG = Minv @ g.T
    core = np.eye(3) + sign * (g @ MG)
    return np.asarray(Minv - sign * MG @ np.linalg.solve(core, MG.T))


@dataclass(frozen=True)
class TaskSelection:
    """index : (n,) chosen pool rows (sorted); rms_mm : predicted RMS TCP error over the task
    volume, mm; path_rms_mm : (n,) the greedy path's predicted RMS after each added
    configuration (before the exchanges), mm; exchanges : accepted swaps; method."""

    index: NDArray[np.int64]
    rms_mm: float
    path_rms_mm: Array
    exchanges: int
    method: str


def predicted_mean_mm(d: TaskDesign, Minv: Array, noise_scale: float = 1.0) -> float:
    """Predicted mean TCP error over the task volume, mm, for the inverse information Minv
    (P, P), with every noise source scaled by noise_scale."""
    cov = Minv[: d.k, : d.k] * noise_scale**2
    return predict_from_covariance(d.QJ, cov).mean_mm


def greedy_path(
    d: TaskDesign,
    n_max: int,
    *,
    target_rms_mm: float | None = None,
    target_mean_mm: float | None = None,
    noise_scale: float = 1.0,
    start: NDArray[np.int64] | None = None,
    allowed: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.int64], Array]:
    """Add configurations one at a time, each the one that lowers phi most, until n_max are
    added or the prediction reaches a target (RMS from phi, or the sampled mean, mm; noise
    scaled by noise_scale). start : rows already measured; allowed : (n_pool,) rows that may
    be added. Returns (order of added rows, predicted RMS after each, mm)."""
    chosen = np.zeros(len(d.A), dtype=bool)
    base = np.asarray([] if start is None else start, dtype=np.int64)
    chosen[base] = True
    blocked = np.zeros(len(d.A), dtype=bool) if allowed is None else ~np.asarray(allowed, bool)
    Minv = _inv(d.information(base))
    order: list[int] = []
    path: list[float] = []
    for step in range(n_max):
        s = _scores(d, Minv, d.A, +1.0)
        s[blocked | chosen] = np.inf
        j = int(np.argmin(s))
        if not np.isfinite(s[j]):
            break
        chosen[j] = True
        order.append(j)
        if (step + 1) % REFRESH_EVERY == 0:
            Minv = _inv(d.information(np.flatnonzero(chosen)))
        else:
            Minv = _woodbury(Minv, d.A[j], +1.0)
        path.append(noise_scale * float(np.sqrt(max(np.trace(d.W @ Minv), 0.0))))
        if target_rms_mm is not None and path[-1] <= target_rms_mm:
            break
        if target_mean_mm is not None and predicted_mean_mm(d, Minv, noise_scale) <= (
            target_mean_mm
        ):
            break
    return np.asarray(order, dtype=np.int64), np.asarray(path)


def exchange(
    d: TaskDesign, idx: NDArray[np.int64], *, max_exchanges: int = 2000
) -> tuple[NDArray[np.int64], int]:
    """Fedorov-style size-1 exchanges on phi: add the best candidate, remove the member whose
    removal raises phi least, keep the swap while phi falls (the set size stays)."""
    members = np.zeros(len(d.A), dtype=bool)
    members[np.asarray(idx, dtype=np.int64)] = True
    Minv = _inv(d.information(np.flatnonzero(members)))
    accepted = 0
    for it in range(max_exchanges):
        s_add = _scores(d, Minv, d.A, +1.0)
        s_add[members] = np.inf
        j = int(np.argmin(s_add))
        T1 = _woodbury(Minv, d.A[j], +1.0)
        inside = np.flatnonzero(members)
        s_rem = _scores(d, T1, d.A[inside], -1.0)
        r = int(np.argmin(s_rem))
        if s_add[j] + s_rem[r] >= -1e-12 * max(float(np.trace(d.W @ Minv)), 1e-300):
            break
        i = int(inside[r])
        members[j], members[i] = True, False
        Minv = _woodbury(T1, d.A[i], -1.0)
        accepted += 1
        if (it + 1) % REFRESH_EVERY == 0:
            Minv = _inv(d.information(np.flatnonzero(members)))
    return np.flatnonzero(members).astype(np.int64), accepted


def select(
    d: TaskDesign,
    n: int | None = None,
    *,
    target_rms_mm: float | None = None,
    n_max: int = 60,
    polish: bool = True,
    starts: tuple[NDArray[np.int64], ...] = (),
) -> TaskSelection:
    """I-optimal selection: n configurations, or (n None) as few as reach target_rms_mm
    (at most n_max), by the greedy path, then exchanges at that count.

    starts : further initial sets of the same count (e.g. the D-optimal DETMAX set), each
    exchanged too; the lowest phi wins. The greedy path from a near-empty set is a poor start
    for near-minimal counts (measured on the TX90 pool at n = 10: 0.055 mm predicted RMS from
    the greedy path, 0.045 from the DETMAX set before any exchange), so the planner passes the
    DETMAX set.
    """
    if n is None and target_rms_mm is None:
        raise ValueError("select: give n (a count) or target_rms_mm (a stopping target)")
    if target_rms_mm is not None and not target_rms_mm > 0:
        raise ValueError(f"target_rms_mm is {target_rms_mm}; expected a value > 0, mm")
    count = n if n is not None else n_max
    if count > len(d.A):
        raise ValueError(f"n = {count} exceeds the pool's {len(d.A)} configurations")
    order, path = greedy_path(d, count, target_rms_mm=None if n else target_rms_mm)
    best, best_phi, swaps = np.sort(order), d.phi(order) if len(order) else np.inf, 0
    for init in (order, *[np.asarray(s_, dtype=np.int64) for s_ in starts]):
        if len(init) != len(order) or not len(init):
            continue
        idx, acc = exchange(d, init) if polish else (init, 0)
        phi = d.phi(idx)
        if phi < best_phi:
            best, best_phi, swaps = np.sort(idx), phi, acc
    method = "I-optimal" + (" + exchanges" if polish else " greedy")
    if n is None:
        method += f" (stop at {target_rms_mm:g} mm predicted RMS)"
    return TaskSelection(best, float(np.sqrt(best_phi)), path, swaps, method)


def predict_accuracy(d: TaskDesign, idx: NDArray[np.int64], seed: int = 0) -> PredictedAccuracy:
    """Predicted accuracy after measuring the pool rows idx."""
    cov = _inv(d.information(idx))[: d.k, : d.k]
    return predict_from_covariance(d.QJ, cov, seed)
