"""Choosing n configurations from a pool: DETMAX (Mitchell 1974) and baselines.

Each candidate j contributes the rows ``G_j`` (3, p) of the scaled design Jacobian
(:mod:`multical.planning.design`); a set S has the information matrix
``M = sum_{j in S} G_j^T G_j`` and O1 = det(M)^(1/2p) / sqrt(n): for fixed n, maximising O1
is maximising det M (D-optimality).

DETMAX exchanges points with excursions. An excursion of size k adds, one at a time, the k
candidates that raise det M most, then removes, one at a time, the k members whose removal
lowers it least; it is kept when det M grew. Size-1 excursions are tried first; when one
fails, larger ones (up to ``max_excursion``) are tried before giving up (Mitchell's excursions;
we do not keep his failure sets, the deterministic best-first choices make a failed excursion
fail again). Every step is a rank-3 update (a configuration adds 3 rows), done with the
matrix determinant lemma and the Woodbury identity (three Sherman-Morrison updates at once):

    det(M + G^T G) = det(M) det(I_3 + G M^-1 G^T)
    (M + G^T G)^-1 = M^-1 - M^-1 G^T (I_3 + G M^-1 G^T)^-1 G M^-1

so scoring every candidate costs one (n_pool, 3, p) x (p, p) product, never a determinant of
M. The inverse is refreshed from scratch every ``REFRESH_EVERY`` updates (round-off).

``polish`` ends with Fedorov's (1972) best-pair exchange: every (candidate in, member out)
swap scored at once by the rank-6 form of the lemma,
``det(M - g_i^T g_i + g_j^T g_j) / det M = det(I_6 + V M^-1 U)`` with ``U = [g_j^T, g_i^T]``
and ``V = [g_j; -g_i]``; the best swap is made until none raises det M. It is slower
(n x n_pool 6 x 6 determinants per swap) and lifts DETMAX out of the local optima that its
one-at-a-time excursions cannot leave (measured: 0.2-1 % higher O1 on TX90 pools).

O2-O5 (selectable) use the same exchange with the index of the updated set evaluated
directly (eigenvalues of every candidate's updated matrix, batched).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from multical.measurement.errors import InputError
from multical.observability.indices import Observability
from multical.planning.design import observability_of

Array = NDArray[np.float64]
Criterion = Literal["O1", "O2", "O3", "O4", "O5"]
REFRESH_EVERY = 25


@dataclass(frozen=True)
class Selection:
    """index : (n,) chosen pool rows (sorted); observability of the chosen set; exchanges :
    accepted excursions; method : how it was chosen."""

    index: NDArray[np.int64]
    observability: Observability
    exchanges: int
    method: str


def _info(G: Array, idx: NDArray[np.int64]) -> Array:
    Gi = G[idx].reshape(-1, G.shape[-1])
    return np.asarray(Gi.T @ Gi)


def _inv(M: Array) -> Array:
    return np.asarray(np.linalg.inv(M))


def _lemma(G: Array, Minv: Array, sign: float) -> tuple[Array, Array]:
    """For all rows: H = G M^-1 G^T (k, 3, 3) and det(I + sign H) (k,)."""
    GM = G @ Minv  # (k, 3, p)
    H = GM @ np.swapaxes(G, 1, 2)
    A = np.eye(3) + sign * H
    return H, np.linalg.det(A)


def _woodbury(Minv: Array, g: Array, sign: float) -> Array:
    """Inverse of M + sign g^T g from M^-1; g (3, p)."""
    MG = Minv @ g.T  # (p, 3)
    core = np.eye(3) + sign * (g @ MG)
    return np.asarray(Minv - sign * MG @ np.linalg.solve(core, MG.T))


def _criterion_values(M: Array, name: Criterion, n: int) -> Array:
    """Index of information matrices M (k, p, p) of n configurations each."""
    lam = np.clip(np.linalg.eigvalsh(M), 0.0, None)
    s = np.sqrt(lam)  # ascending
    smin, smax = s[..., 0], s[..., -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        if name == "O1":
            return np.asarray(np.log(np.maximum(lam, 1e-300)).sum(-1))
        if name == "O2":
            return np.asarray(smin / smax)
        if name == "O3":
            return np.asarray(smin)
        if name == "O4":
            return np.asarray(smin**2 / smax)
        return np.asarray(np.where(smin > 0, 1.0 / np.sum(1.0 / s, -1), 0.0))


def _start(G: Array, n: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """A random n-subset with a non-singular information matrix."""
    p = G.shape[-1]
    for _ in range(50):
        idx = rng.choice(len(G), n, replace=False)
        if np.linalg.matrix_rank(_info(G, idx)) == p:
            return np.asarray(idx, dtype=np.int64)
    raise ValueError(
        f"no random set of {n} configurations identifies all {p} unknowns; "
        "choose a larger n or a richer pool"
    )


def _check(G: Array, n: int) -> None:
    if G.ndim != 3 or G.shape[1] != 3:
        raise ValueError(f"G has shape {G.shape}; expected (n_pool, 3, p) design rows")
    p = G.shape[-1]
    if not 3 * n >= p:
        raise ValueError(
            f"n = {n} configurations give {3 * n} equations for {p} unknowns; "
            f"choose n >= {-(-p // 3)}"
        )
    if n > len(G):
        raise ValueError(f"n = {n} exceeds the pool's {len(G)} configurations")


def greedy(G: Array, n: int) -> Selection:
    """Sequential greedy D-optimal selection from a lightly regularised empty set."""
    _check(G, n)
    p = G.shape[-1]
    eps = 1e-6 * float(np.einsum("kap,kap->", G, G)) / len(G)
    Minv = np.eye(p) / eps
    chosen = np.zeros(len(G), dtype=bool)
    order: list[int] = []
    for step in range(n):
        _, d = _lemma(G, Minv, +1.0)
        d[chosen] = -np.inf
        j = int(np.argmax(d))
        chosen[j] = True
        order.append(j)
        if (step + 1) % REFRESH_EVERY == 0:
            Minv = _inv(_info(G, np.array(order)) + eps * np.eye(p))
        else:
            Minv = _woodbury(Minv, G[j], +1.0)
    idx = np.sort(np.array(order, dtype=np.int64))
    return Selection(idx, observability_of(G[idx]), 0, "greedy")


def random_selection(G: Array, n: int, rng: np.random.Generator) -> Selection:
    """n configurations drawn uniformly without replacement (the baseline)."""
    _check(G, n)
    idx = np.sort(np.asarray(rng.choice(len(G), n, replace=False), dtype=np.int64))
    return Selection(idx, observability_of(G[idx]), 0, "random")


def _detmax_o1(
    G: Array, start: NDArray[np.int64], max_excursion: int, max_exchanges: int
) -> tuple[NDArray[np.int64], int]:
    members = np.zeros(len(G), dtype=bool)
    members[start] = True
    n_updates = 0
    accepted = 0
    M = _info(G, np.flatnonzero(members))
    Minv = _inv(M)
    k = 1
    while accepted < max_exchanges and k <= max_excursion:
        trial = members.copy()
        Tinv = Minv
        gain = 0.0  # log det change of the excursion
        for _ in range(k):
            _, d = _lemma(G, Tinv, +1.0)
            d[trial] = -np.inf
            j = int(np.argmax(d))
            gain += float(np.log(d[j]))
            trial[j] = True
            Tinv = _woodbury(Tinv, G[j], +1.0)
        for _ in range(k):
            idx = np.flatnonzero(trial)
            _, d = _lemma(G[idx], Tinv, -1.0)
            i = int(idx[np.argmax(d)])
            gain += float(np.log(max(float(d.max()), 1e-300)))
            trial[i] = False
            Tinv = _woodbury(Tinv, G[i], -1.0)
        n_updates += 2 * k
        if gain > 1e-10 and not np.array_equal(trial, members):
            members, Minv = trial, Tinv
            accepted += 1
            k = 1
            if n_updates >= REFRESH_EVERY:
                Minv = _inv(_info(G, np.flatnonzero(members)))
                n_updates = 0
        else:
            k += 1
    return np.flatnonzero(members).astype(np.int64), accepted


def _exchange_generic(
    G: Array, start: NDArray[np.int64], criterion: Criterion, max_exchanges: int
) -> tuple[NDArray[np.int64], int]:
    """Size-1 exchanges on any index: add the best candidate, remove the least useful."""
    members = np.zeros(len(G), dtype=bool)
    members[start] = True
    n = len(start)
    A = np.einsum("kap,kaq->kpq", G, G)  # (pool, p, p) per-configuration information
    M = A[members].sum(0)
    best = float(_criterion_values(M[None], criterion, n)[0])
    accepted = 0
    for _ in range(max_exchanges):
        out = np.flatnonzero(~members)
        add = _criterion_values(M[None] + A[out], criterion, n + 1)
        j = int(out[np.argmax(add)])
        M1 = M + A[j]
        inside = np.flatnonzero(members)
        rem = _criterion_values(M1[None] - A[inside], criterion, n)
        r = int(np.argmax(rem))
        if rem[r] <= best * (1 + 1e-12) + 1e-300:
            break
        i = int(inside[r])
        members[j], members[i] = True, False
        M, best = M1 - A[i], float(rem[r])
        accepted += 1
    return np.flatnonzero(members).astype(np.int64), accepted


def detmax(
    G: Array,
    n: int,
    *,
    criterion: Criterion = "O1",
    start: NDArray[np.int64] | Literal["greedy", "random"] = "greedy",
    rng: np.random.Generator | None = None,
    max_excursion: int = 3,
    max_exchanges: int = 10_000,
    restarts: int = 1,
    polish: bool = False,
) -> Selection:
    """Choose n of the pool's configurations maximising ``criterion`` (module doc).

    G : (n_pool, 3, p) scaled design rows of the pool; start : an initial set (n,) of pool
    rows, ``"greedy"`` (the greedy selection) or ``"random"`` (a random full-rank set);
    restarts : runs in all, the first from ``start`` and the others from random sets; the best
    is returned; polish : finish (O1 only) with Fedorov's best-pair exchange (module doc).
    The index has many local optima about 1 % apart (measured on TX90 pools): a few starts
    and the polish land within a few 0.1 % of the best of many runs.
    """
    _check(G, n)
    rng = rng or np.random.default_rng(0)
    if restarts > 1:
        runs = [
            detmax(
                G,
                n,
                criterion=criterion,
                start=start,
                rng=rng,
                max_excursion=max_excursion,
                max_exchanges=max_exchanges,
            )
        ]
        for _ in range(restarts - 1):
            runs.append(
                detmax(
                    G,
                    n,
                    criterion=criterion,
                    start="random",
                    rng=rng,
                    max_excursion=max_excursion,
                    max_exchanges=max_exchanges,
                )
            )
        best = max(runs, key=lambda s: float(getattr(s.observability, criterion)))
        if polish and criterion == "O1":
            idx, swaps = fedorov_polish(G, best.index)
            return Selection(
                idx,
                observability_of(G[idx]),
                sum(r.exchanges for r in runs) + swaps,
                f"{best.method} (best of {restarts} starts) + Fedorov polish",
            )
        return Selection(
            best.index,
            best.observability,
            sum(r.exchanges for r in runs),
            f"{best.method} (best of {restarts} starts)",
        )
    if isinstance(start, str):
        init = greedy(G, n).index if start == "greedy" else _start(G, n, rng)
    else:
        init = np.unique(np.asarray(start, dtype=np.int64))
        if len(init) != n:
            raise ValueError(f"start has {len(init)} distinct rows; expected n = {n}")
    if criterion == "O1":
        idx, acc = _detmax_o1(G, init, max_excursion, max_exchanges)
        if polish:
            idx, swaps = fedorov_polish(G, idx)
            return Selection(idx, observability_of(G[idx]), acc + swaps, "detmax-O1 + Fedorov")
    elif criterion in ("O2", "O3", "O4", "O5"):
        idx, acc = _exchange_generic(G, init, criterion, max_exchanges)
    else:
        raise ValueError(f"criterion {criterion!r}: choose one of O1, O2, O3, O4, O5")
    return Selection(idx, observability_of(G[idx]), acc, f"detmax-{criterion}")


def _det3(A: Array) -> Array:
    """Determinants of (..., 3, 3) matrices, closed form (far faster than LU for many)."""
    return np.asarray(
        A[..., 0, 0] * (A[..., 1, 1] * A[..., 2, 2] - A[..., 1, 2] * A[..., 2, 1])
        - A[..., 0, 1] * (A[..., 1, 0] * A[..., 2, 2] - A[..., 1, 2] * A[..., 2, 0])
        + A[..., 0, 2] * (A[..., 1, 0] * A[..., 2, 1] - A[..., 1, 1] * A[..., 2, 0])
    )


def pair_exchange_ratios(G: Array, members: NDArray[np.int64], Minv: Array) -> Array:
    """(n_out, n_in) det ratios of swapping candidate j (not in ``members``) for member i.

    G : (n_pool, 3, p); members : (n,) pool rows; Minv : inverse information of the members.
    Rows follow ``np.flatnonzero(~in_set)``, columns ``members`` in the given order. The 6 x 6
    lemma matrix ``[[I + A_jj, -A_ji], [A_ij, I - A_ii]]`` (``A_ab = g_a M^-1 g_b^T``) is
    reduced by its Schur complement: ``det = det(B11) det(B22 - B21 B11^-1 B12)``.
    """
    inside = np.zeros(len(G), dtype=bool)
    inside[members] = True
    Gi, Gj = G[members], G[~inside]
    o, i, p = len(Gj), len(Gi), G.shape[-1]
    GjM = Gj @ Minv  # (o, 3, p)
    B11 = np.eye(3) + GjM @ np.swapaxes(Gj, 1, 2)  # (o, 3, 3)
    A_ji = (GjM.reshape(3 * o, p) @ Gi.reshape(3 * i, p).T).reshape(o, 3, i, 3)
    A_ji = A_ji.transpose(0, 2, 1, 3)  # (o, i, 3, 3): g_j M^-1 g_i^T
    B22 = np.eye(3) - (Gi @ Minv) @ np.swapaxes(Gi, 1, 2)  # (i, 3, 3)
    # (o, 3, 3) = B11^-1; the identity broadcast explicitly: numpy < 2 takes a (3, 3) b with
    # an (o, 3, 3) a for a stack of three vectors and raises
    X = np.linalg.solve(B11, np.broadcast_to(np.eye(3), B11.shape))
    # B21 B11^-1 B12 = A_ij B11^-1 (-A_ji) with A_ij = A_ji^T
    S = B22[None] + np.swapaxes(A_ji, 2, 3) @ X[:, None] @ A_ji
    return np.asarray(_det3(B11)[:, None] * _det3(S))


def fedorov_polish(
    G: Array, index: NDArray[np.int64], max_swaps: int = 500
) -> tuple[NDArray[np.int64], int]:
    """Best-pair exchanges (module doc) from the set ``index`` until none raises det M."""
    members = np.zeros(len(G), dtype=bool)
    members[index] = True
    swaps = 0
    while swaps < max_swaps:
        ins, outs = np.flatnonzero(members), np.flatnonzero(~members)
        Minv = _inv(_info(G, ins))
        d = pair_exchange_ratios(G, ins, Minv)
        o, i = np.unravel_index(int(np.argmax(d)), d.shape)
        if d[o, i] <= 1.0 + 1e-10:
            break
        members[outs[o]], members[ins[i]] = True, False
        swaps += 1
    return np.flatnonzero(members).astype(np.int64), swaps


def naive_exchange(G: Array, start: NDArray[np.int64], max_exchanges: int = 10_000) -> Selection:
    """The benchmark's baseline: size-1 DETMAX exchanges that recompute every candidate's
    determinant with ``slogdet`` instead of the determinant lemma (same choices)."""
    members = np.zeros(len(G), dtype=bool)
    members[start] = True
    A = np.einsum("kap,kaq->kpq", G, G)
    M = A[members].sum(0)
    logdet = float(np.linalg.slogdet(M)[1])
    accepted = 0
    for _ in range(max_exchanges):
        out = np.flatnonzero(~members)
        j = int(out[np.argmax(np.linalg.slogdet(M[None] + A[out])[1])])
        M1 = M + A[j]
        inside = np.flatnonzero(members | (np.arange(len(G)) == j))
        ld = np.linalg.slogdet(M1[None] - A[inside])[1]
        r = int(np.argmax(ld))
        if ld[r] <= logdet + 1e-10 or inside[r] == j:
            break
        members[j], members[inside[r]] = True, False
        M, logdet = M1 - A[inside[r]], float(ld[r])
        accepted += 1
    idx = np.flatnonzero(members).astype(np.int64)
    return Selection(idx, observability_of(G[idx]), accepted, "naive-exchange")


def cover_positions(
    G: Array,
    selection: Selection,
    position_index: NDArray[np.int64],
    n_positions: int,
    min_per_position: int,
) -> Selection:
    """Exchange configurations until every mounting position has ``min_per_position`` of them.

    DETMAX may leave a position out when others carry more information; a workflow that
    mounts the device at every position (and a fit that should not lean on four) wants each
    one used. For each short position the pool row there with the largest determinant gain
    comes in and the chosen row whose removal costs least (at a position with spare rows)
    goes out, by the matrix determinant lemma. The O1 given up is in the result's
    ``observability`` (compare with the input's).
    """
    idx = [int(i) for i in selection.index]
    if min_per_position <= 0:
        return selection
    if n_positions * min_per_position > len(idx):
        raise InputError(
            "min_per_position",
            f"is {min_per_position}; {n_positions} positions x {min_per_position} exceeds the "
            f"{len(idx)} configurations",
        )
    swaps = 0
    for p in range(n_positions):
        at_p = np.flatnonzero(position_index == p)
        while sum(position_index[i] == p for i in idx) < min_per_position:
            free = np.setdiff1d(at_p, idx)
            if len(free) == 0:
                raise InputError(
                    "min_per_position", f"position {p + 1} has too few feasible configurations"
                )
            Minv = _inv(_info(G, np.asarray(idx)))
            _, gain = _lemma(G[free], Minv, +1.0)
            c = int(free[int(np.argmax(gain))])
            counts = np.bincount(position_index[idx], minlength=n_positions)
            spare = [i for i in idx if counts[position_index[i]] > min_per_position]
            M_in = _info(G, np.asarray([*idx, c]))
            _, keep = _lemma(G[np.asarray(spare)], _inv(M_in), -1.0)
            r = spare[int(np.argmax(keep))]
            idx = [i for i in idx if i != r] + [c]
            swaps += 1
    out = np.sort(np.asarray(idx, dtype=np.int64))
    return Selection(out, observability_of(G[out]), selection.exchanges + swaps, selection.method)
