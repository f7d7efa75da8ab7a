"""Observability indices of an identification Jacobian (Sun & Hollerbach 2008).

For the scaled Jacobian of n configurations and m parameters with singular values
sigma_1 >= ... >= sigma_m:

- O1 = (sigma_1 ... sigma_m)^(1/m) / sqrt(n)   (Borm & Menq; D-optimality)
- O2 = sigma_m / sigma_1                        (Driels & Pathre; inverse condition number)
- O3 = sigma_m                                  (Nahvi et al.; E-optimality)
- O4 = sigma_m^2 / sigma_1                      (Nahvi & Hollerbach; noise amplification)
- O5 = 1 / sum(1 / sigma_i)                     (Sun & Hollerbach; A-optimality-like)

The paper selects configurations by O1. The Jacobian is scaled so that every column is a
length per length (see :func:`multical.identify.parameters.physical_scale`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike


@dataclass(frozen=True)
class Observability:
    O1: float
    O2: float
    O3: float
    O4: float
    O5: float
    condition_number: float
    n_configurations: int
    n_parameters: int

    def as_dict(self) -> dict[str, float | int | None]:
        """Plain values for JSON; an infinite condition number (rank deficiency) becomes None."""
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in asdict(self).items()
        }

    @classmethod
    def from_dict(cls, d: dict[str, float | int | None]) -> Observability:
        vals = {k: (float("inf") if v is None else v) for k, v in d.items()}
        return cls(**vals)  # type: ignore[arg-type]


def observability_from_singular_values(sigma: ArrayLike, n_configurations: int) -> Observability:
    """Indices from singular values (any order) of a Jacobian over n configurations."""
    s = np.asarray(sigma, dtype=float).ravel().tolist()  # a few dozen: Python floats
    m = len(s)
    smax, smin = max(s), min(s)
    if smin > 0:
        o1 = math.exp(math.fsum(map(math.log, s)) / m) / math.sqrt(n_configurations)
        o5 = 1.0 / math.fsum(1.0 / v for v in s)
    else:
        o1 = o5 = 0.0
    return Observability(
        O1=o1,
        O2=smin / smax if smax > 0 else 0.0,
        O3=smin,
        O4=smin**2 / smax if smax > 0 else 0.0,
        O5=o5,
        condition_number=smax / smin if smin > 0 else float("inf"),
        n_configurations=int(n_configurations),
        n_parameters=int(m),
    )


def observability(J_scaled: ArrayLike, n_configurations: int) -> Observability:
    """Indices of a scaled Jacobian (3n, m) (or (n, 3, m)) over n configurations."""
    J = np.asarray(J_scaled, dtype=float)
    J = J.reshape(-1, J.shape[-1])
    # Singular values as square roots of the normal matrix's eigenvalues: twice as fast as an
    # SVD at these sizes, and accurate for the condition numbers that matter (< 1e6).
    lam = np.linalg.eigvalsh(J.T @ J)
    return observability_from_singular_values(np.sqrt(np.clip(lam, 0.0, None)), n_configurations)
