"""Initial estimate of the device pose ``T_base_W`` from nominal TCPs (digest Eq. 4-6)."""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

from multical.kinematics.transforms import kabsch, make_T, nearest_rotation

Array = NDArray[np.float64]
InitialFrame = Literal["kabsch", "eq4"]


def initial_frame_eq4(p_W: Array, p_base: Array) -> Array:
    """The paper's start: affine least squares ``T1 = [p^n][p^m]^T ([p^m][p^m]^T)^-1`` (Eq. 4),
    rotation orthogonalised by ``(R1 R1^T)^(-1/2) R1`` (Eq. 5); translation refitted to the
    centroids for that rotation.

    p_W : (n, 3) measured ball centres in W; p_base : (n, 3) nominal TCPs in the base frame, mm.
    Returns ``T_base_W`` (4, 4). Ill-conditioned when the p_W are nearly coplanar, as the five
    fixture positions are (their z spread is ~1 mm against ~400 mm in x, y).
    """
    Pm = np.vstack([p_W.T, np.ones(len(p_W))])
    Pn = np.vstack([p_base.T, np.ones(len(p_base))])
    T1 = Pn @ Pm.T @ np.linalg.pinv(Pm @ Pm.T)
    R2 = nearest_rotation(T1[:3, :3])
    t = p_base.mean(0) - R2 @ p_W.mean(0)
    return make_T(R2, t)


def initial_frame(p_W: Array, p_base: Array, method: InitialFrame = "kabsch") -> Array:
    """``T_base_W`` (4, 4) mapping measured points p_W (n, 3) onto nominal TCPs p_base (n, 3).

    ``kabsch`` (default) is the rigid least-squares fit by SVD: well posed for any three
    non-collinear points, so the nearly coplanar fixture does not hurt it. ``eq4`` is the
    paper's affine fit, kept for comparison (see docs/conventions.md).
    """
    if method == "kabsch":
        return kabsch(p_W, p_base)
    if method == "eq4":
        return initial_frame_eq4(p_W, p_base)
    raise ValueError(f"initial_frame is {method!r}; expected 'kabsch' or 'eq4'")
