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

    @property
    def full_rank(self) -> bool:
        return self.rank == self.n_unknowns


def _describe(vec: Array, names: list[str], top: int = 4) -> str:
    order = np.argsort(-np.abs(vec))
    parts = [f"{vec[j]:+.2f} {names[j]}" for j in order[:top] if abs(vec[j]) >= 0.1]
    return " ".join(parts) if parts else names[int(order[0])]


def analyse(J: Array, names: list[str]) -> Identifiability:
    """Rank analysis of the identification Jacobian J (m, p) with column names ``names``.

    Columns are scaled to unit norm first, so the test does not depend on units.
    """
    norms = np.linalg.norm(J, axis=0)
    scale = np.where(norms > 1e-12 * max(norms.max(), 1e-300), norms, np.inf)
    Jn = J / scale
    _, s, Vt = np.linalg.svd(Jn, full_matrices=False)
    p = J.shape[1]
    s_full = np.zeros(p)
    s_full[: s.size] = s
    smax = s_full[0] if s_full[0] > 0 else 1.0
    keep = s_full > RANK_RTOL * smax
    rank = int(keep.sum())
    V = np.zeros((p, p))
    V[:, : Vt.shape[0]] = Vt.T
    if Vt.shape[0] < p:  # fewer equations than unknowns: complete the basis
        q, _ = np.linalg.qr(np.hstack([Vt.T, np.eye(p)]))
        V = q[:, :p]
    null = V[:, ~keep]
    result = Identifiability(rank, p, s_full, None)
    if rank < p:
        # Map back to physical coordinates: delta = diag(1/scale) V_r z.
        result.basis = V[:, keep] / scale[:, None]
        result.basis[~np.isfinite(result.basis)] = 0.0
        result.null_directions = [_describe(null[:, j], names) for j in range(null.shape[1])]
        share = np.linalg.norm(null, axis=1)
        result.unidentifiable = [names[j] for j in range(p) if share[j] > 0.5]
    weak = np.flatnonzero(keep & (s_full < WEAK_RTOL * smax))
    result.weak_directions = [
        f"{_describe(V[:, j], names)} (singular value ratio {s_full[j] / smax:.1e})" for j in weak
    ]
    return result


def coupled_pairs(correlation: Array, names: list[str], limit: float = COUPLING_ABS_RHO) -> list[tuple[str, str, float]]:
    """Pairs (name_i, name_j, rho) with |rho| > limit, strongest first."""
    c = np.asarray(correlation)
    iu = np.triu_indices_from(c, k=1)
    rho = c[iu]
    sel = np.flatnonzero(np.abs(rho) > limit)
    sel = sel[np.argsort(-np.abs(rho[sel]))]
    return [(names[iu[0][k]], names[iu[1][k]], float(rho[k])) for k in sel]
