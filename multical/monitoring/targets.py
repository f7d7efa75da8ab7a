"""Choosing the k check targets at the home position (docs/monitoring.md).

A check sees the drift parameters only through the differences between its targets (the mean
deviation also carries an unknown device translation), so a target set is judged by the
centred drift Jacobian ``G_c`` (k*3, m): ``G_i - mean_j G_j`` in W, angles scaled to arc at
1 m. Its smallest singular value (O3) is the TCP motion the weakest drift combination makes
over the set; the greedy below adds, one at a time, the candidate that most increases
``sum log(lambda + eps)`` of ``G_c^T G_c`` (a regularised D-optimality, which still ranks sets
while fewer than m directions are seen) and reports O3 of the result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from multical.measurement.errors import InputError
from multical.monitoring.check import CheckModel

Array = NDArray[np.float64]


@dataclass(frozen=True)
class CheckTargets:
    """index : (k,) chosen rows of the candidates, in the order chosen;
    joints_deg : (k, N) their joints, deg; o3_mm : smallest singular value of the centred,
    scaled drift Jacobian over them (TCP mm per mm of parameter, angles as arc at 1 m)."""

    index: NDArray[np.int64]
    joints_deg: Array
    o3_mm: float


def _scaled_jacobian(model: CheckModel, joints_deg: Array) -> Array:
    scale = model.drift_scale()
    return model.drift_jacobian_W(joints_deg) / scale


def check_o3_mm(model: CheckModel, joints_deg: ArrayLike) -> float:
    """O3 (mm) of a check target set joints_deg (k, N): see the module doc."""
    G = _scaled_jacobian(model, np.atleast_2d(np.asarray(joints_deg, dtype=float)))
    Gc = (G - G.mean(axis=0)).reshape(-1, G.shape[2])
    return float(np.linalg.svd(Gc, compute_uv=False)[-1])


def select_check_targets(
    model: CheckModel, candidates_deg: ArrayLike, k: int, eps_mm2: float = 1e-6
) -> CheckTargets:
    """Greedy choice of k check targets from candidates_deg (n, N), joints in deg, that all put
    the ball on the home datum (e.g. the planning pool's configurations at the home position).

    model : the calibrated model and the drift parameters to be sensitive to; eps_mm2 : the
    regulariser of the log-determinant, mm^2.
    """
    Q = np.asarray(candidates_deg, dtype=float)
    if Q.ndim != 2 or not np.all(np.isfinite(Q)):
        raise InputError("candidates_deg", f"has shape {Q.shape}; expected finite (n, N), deg")
    if not 2 <= k <= len(Q):
        raise InputError("k", f"is {k}; choose 2 <= k <= {len(Q)} (the number of candidates)")
    G = _scaled_jacobian(model, Q)  # (n, 3, m)
    m = G.shape[2]
    GtG = np.einsum("nam,nap->nmp", G, G)  # (n, m, m)
    chosen: list[int] = []
    S = np.zeros((m, m))
    s = np.zeros((3, m))
    free = np.ones(len(Q), dtype=bool)
    for step in range(k):
        tot = s[None] + G  # (n, 3, m) sum over the set with each candidate
        M = S[None] + GtG - np.einsum("nam,nap->nmp", tot, tot) / (step + 1)
        lam = np.clip(np.linalg.eigvalsh(M), 0.0, None)
        score = np.sum(np.log(lam + eps_mm2), axis=1)
        score[~free] = -np.inf
        best = int(np.argmax(score))
        chosen.append(best)
        free[best] = False
        S, s = S + GtG[best], s + G[best]
    idx = np.array(chosen, dtype=np.int64)
    return CheckTargets(idx, Q[idx], check_o3_mm(model, Q[idx]))
