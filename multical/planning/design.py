"""Per-configuration rows of the identification Jacobian a plan is judged by.

The same design Jacobian the identification's rank test uses (``multical.identify.design``):
the default error set (21 errors for the TX90) plus the 6D pose of W, pose columns taken at
the model TCP (as if the readings fitted exactly), every column scaled by
``physical_scale`` (angles as arc length at 1 m). A configuration contributes 3 rows.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from multical.identify.design import design_jacobian
from multical.observability.indices import Observability, observability_from_singular_values

Array = NDArray[np.float64]


def design_rows(
    tcp_mdh: Array, q_rad: Array, T_base_W: Array, mask: NDArray[np.bool_] | None = None
) -> Array:
    """Scaled design Jacobian rows G (n, 3, p), TCP mm per mm of parameter.

    tcp_mdh : (N, 5) nominal TCP model; q_rad : (n, N) joints, rad; T_base_W : (4, 4) the
    (planned) device pose, mm; mask : (5N,) errors identified (default: the minimal set).
    """
    return design_jacobian(tcp_mdh, q_rad, t_base_W_mm=np.asarray(T_base_W)[:3, 3], mask=mask)


def observability_of(G: Array) -> Observability:
    """O1-O5 of the configurations whose rows are G (n, 3, p)."""
    lam = np.linalg.eigvalsh(np.einsum("nap,naq->pq", G, G))
    return observability_from_singular_values(np.sqrt(np.clip(lam, 0.0, None)), len(G))
