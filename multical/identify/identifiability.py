"""Identifiability of the unknowns from a configuration set: rank, weak directions, couplings."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

RANK_RTOL = 1e-6
"""Singular values below this fraction of the largest (unit-column scaling) count as zero:
the direction is not identified and is left at its nominal value."""
WEAK_RTOL = 1e-3
"""Directions below this fraction are identified but amplify noise ~1/fraction: warned."""
COUPLING_ABS_RHO = 0.95
"""Parameter pairs correlated beyond this are reported as coupled (the paper's Table S1)."""


@dataclass
class Identifiability:
    """What the configuration set can identify.

    ``basis`` (p, r) spans the identified directions of the unknowns (identity when full rank);
    ``null_directions`` names each unidentified combination; ``unidentifiable`` lists the
    parameters mostly in the null space.
    """

    rank: int
    n_unknowns: int
    singular_values: Array
    basis: Array | None
    null_directions: list[str] = field(default_factory=list)
    weak_directions: list[str] = field(default_factory=list)
    unidentifiable: list[str] = field(default_factory=list)
    unfixed: list[str] = field(default_factory=list)
    """Pose unknowns left free inside an unidentified combination (no standard error)."""

    @property
    def full_rank(self) -> bool:
        return self.rank == self.n_unknowns


def _describe(vec: Array, names: list[str], top: int = 4) -> str:
    order = np.argsort(-np.abs(vec))
    parts = [f"{vec[j]:+.2f} {names[j]}" for j in order[:top] if abs(vec[j]) >= 0.1]
    return " ".join(parts) if parts else names[int(order[0])]


NULL_SHARE = 0.3
"""A column takes part in an unidentified combination when its weight there is at least this
fraction of the combination's largest weight."""


def _drop_dependent(
    Jn: Array, priority: NDArray[np.int64], threshold: float, droppable: NDArray[np.bool_]
) -> list[int]:
    """Columns to keep: while the kept set has combinations with singular value below
    ``threshold``, drop, among the droppable columns with real weight in one of them, the one
    of lowest priority (latest in ``priority``).

    Dropping from inside an actual null combination (rather than keeping columns greedily in
    priority order) never removes a column that is merely nearly parallel to another by
    round-off. Only ``droppable`` columns (the MDH errors, whose nominal value is a real
    prior) are ever dropped: a combination of pose columns alone is left to the solver's
    damping, since pinning the device pose at its rough initial estimate would bias the errors
    wherever that direction is weakly, not exactly, unobservable.
    """
    rank_of = {int(j): r for r, j in enumerate(priority)}
    kept = sorted(rank_of)
    while kept:
        lam, V = np.linalg.eigh(Jn[:, kept].T @ Jn[:, kept])
        weak = np.flatnonzero(np.sqrt(np.clip(lam, 0.0, None)) <= threshold)
        candidates: set[int] = set()
        for w in weak:
            weight = np.abs(V[:, w])
            candidates |= {
                kept[i]
                for i in np.flatnonzero(weight >= NULL_SHARE * weight.max())
                if droppable[kept[i]]
            }
        if not candidates:
            break
        kept.remove(max(candidates, key=lambda j: rank_of[j]))
    return kept


def analyse(
    J: Array,
    names: list[str],
    scale: Array,
    priority: NDArray[np.int64] | None = None,
    droppable: NDArray[np.bool_] | None = None,
) -> Identifiability:
    """Rank analysis of the identification Jacobian J (m, p) with column names ``names``.

    ``scale`` (p,) turns parameters into lengths (``physical_scale``): the analysis is of
    ``J / scale``, whose columns are TCP mm per mm of parameter (angles as arc at 1 m). A
    parameter the TCP barely feels in those terms is reported weak or unidentifiable, as it
    is; scaling columns to unit norm instead would hide that. The singular values are also
    those of the observability indices.

    When the set is rank deficient, the unknowns are chosen greedily in ``priority`` order
    (default: as given) and the rest are held at nominal and named unidentifiable, rather
    than spreading a minimum-norm solution over them: a dropped error then really is zero.
    """
    Jn = J / scale
    # Spectrum (and right singular vectors) from the normal matrix: eigh of (p, p) costs half
    # an SVD of (m, p) here, and a singular-value ratio of RANK_RTOL (an eigenvalue ratio of
    # RANK_RTOL^2 = 1e-12) is still far above its round-off (~1e-16 of the largest).
    N = Jn.T @ Jn
    lam = np.linalg.eigvalsh(N)[::-1]
    p = J.shape[1]
    s_full = np.sqrt(np.maximum(lam, 0.0))  # = np.clip(lam, 0, None), without its wrapper
    smax = float(s_full[0]) if s_full[0] > 0 else 1.0
    # Common case first, from the smallest singular value alone: all kept, none weak.
    smin = float(s_full[-1])
    if smin > RANK_RTOL * smax and not smin < WEAK_RTOL * smax:
        return Identifiability(p, p, s_full, None)
    keep = s_full > RANK_RTOL * smax
    rank = int(np.count_nonzero(keep))
    result = Identifiability(rank, p, s_full, None)
    weak = np.flatnonzero(keep & (s_full < WEAK_RTOL * smax))
    if rank == p and weak.size == 0:
        return result  # nothing to name, no basis needed
    lam, V = np.linalg.eigh(N)
    V = V[:, ::-1]
    null = V[:, ~keep]
    if rank < p:
        order = np.arange(p) if priority is None else np.asarray(priority)
        can_drop = np.ones(p, dtype=bool) if droppable is None else droppable
        kept = _drop_dependent(Jn, order, RANK_RTOL * smax, can_drop)
        result.basis = np.eye(p)[:, kept] if len(kept) < p else None
        result.null_directions = [_describe(null[:, j], names) for j in range(null.shape[1])]
        result.unidentifiable = [names[j] for j in range(p) if j not in set(kept)]
        if len(kept) > rank - 0:  # pose-only combinations remain among the kept columns
            lam_k, V_k = np.linalg.eigh(Jn[:, kept].T @ Jn[:, kept])
            null_k = V_k[:, np.sqrt(np.clip(lam_k, 0.0, None)) <= RANK_RTOL * smax]
            share = np.linalg.norm(null_k, axis=1) if null_k.size else np.zeros(len(kept))
            result.unfixed = [names[kept[i]] for i in np.flatnonzero(share > 0.3)]
    result.weak_directions = [
        f"{_describe(V[:, j], names)} (singular value ratio {s_full[j] / smax:.1e})" for j in weak
    ]
    return result


def coupled_pairs(
    correlation: Array, names: list[str], limit: float = COUPLING_ABS_RHO
) -> list[tuple[str, str, float]]:
    """Pairs (name_i, name_j, rho) with |rho| > limit, strongest first."""
    c = np.asarray(correlation)
    ii, jj = (np.abs(c) > limit).nonzero()  # row by row, as np.nonzero(np.triu(c, 1)) orders
    pairs = [
        (names[i], names[j], float(c[i, j]))
        for i, j in zip(ii.tolist(), jj.tolist(), strict=True)
        if i < j
    ]
    return sorted(pairs, key=lambda t: -abs(t[2]))


@dataclass(frozen=True)
class ErrorSet:
    """The MDH errors a TCP-position calibration can identify for a table, from its structure.

    mask : (N, 5) identified errors; left_out : {name: why} for every error not in the mask,
    the why naming the combination (with the W pose) that makes it dependent.
    """

    mask: NDArray[np.bool_]
    left_out: dict[str, str]


def structural_error_set(
    tcp_mdh: Array, joint_limits_rad: Array, n_configurations: int = 200, seed: int = 0
) -> ErrorSet:
    """The identifiable error set of a TCP model (rod folded in), found from its Jacobian.

    The identification Jacobian of the position residual ``T(x) p_W - f(q, e)`` over all 5N
    MDH errors and the 6 pose unknowns of W, at ``n_configurations`` random joint vectors
    within the limits (a generic design: what no design can identify is structural). Columns
    are dropped, lowest priority first, from inside each null combination (:func:`analyse`);
    priority follows the table (earlier links first; theta, d, a, alpha, beta), so a parallel
    pair keeps its beta and loses the later link's d, as Hayati's convention intends.
    """
    from multical.identify.parameters import ANGLE_SCALE_MM, error_names
    from multical.kinematics.mdh import tcp_jacobian

    m = np.asarray(tcp_mdh, dtype=float)
    N = m.shape[0]
    lim = np.asarray(joint_limits_rad, dtype=float)
    q = np.random.default_rng(seed).uniform(lim[:, 0], lim[:, 1], (n_configurations, N))
    p, J = tcp_jacobian(m, q)  # (n, 3), (n, 3, 5N)
    n = len(q)
    skew = np.zeros((n, 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -p[:, 2], p[:, 1], -p[:, 0]
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = p[:, 2], -p[:, 1], p[:, 0]
    pose = np.concatenate([np.broadcast_to(np.eye(3), (n, 3, 3)), -skew], axis=2)
    full = np.concatenate([J, pose], axis=2).reshape(3 * n, 5 * N + 6)
    names = [*error_names(N), "x_W", "y_W", "z_W", "rx_W", "ry_W", "rz_W"]
    angle = np.tile([True, False, False, True, True], N)
    scale = np.concatenate([np.where(angle, ANGLE_SCALE_MM, 1.0), [1, 1, 1] + [ANGLE_SCALE_MM] * 3])
    # the pose first (it is always estimated), then the errors in table order
    priority = np.concatenate([np.arange(5 * N, 5 * N + 6), np.arange(5 * N)])
    droppable = np.concatenate([np.ones(5 * N, dtype=bool), np.zeros(6, dtype=bool)])
    res = analyse(full, names, scale, priority, droppable)
    kept = set(range(5 * N + 6)) - {names.index(u) for u in res.unidentifiable}
    mask = np.array([j in kept for j in range(5 * N)]).reshape(N, 5)
    Jn = full / scale
    left_out = {}
    for name in res.unidentifiable:
        j = names.index(name)
        cols = sorted(kept)
        coef, *_ = np.linalg.lstsq(Jn[:, cols], Jn[:, j], rcond=None)
        top = np.argsort(-np.abs(coef))[:3]
        combo = " ".join(f"{coef[t]:+.2f} {names[cols[t]]}" for t in top if abs(coef[t]) > 1e-3)
        left_out[name] = f"equals {combo}" if combo else "does not move the TCP"
    return ErrorSet(mask, left_out)
