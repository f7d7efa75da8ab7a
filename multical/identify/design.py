"""The design Jacobian: the identification Jacobian of a configuration set as if the
readings fitted exactly. One definition for the solver's rank test, the planner (O1, DETMAX)
and the simulation study's selection.

Residual ``r = f(q, e) - (Exp(omega) R p_W + t + v)``; with ``w = R p_W`` (base axes, mm):
``d r / d omega = [w]_x`` and ``d r / d v = -I``. In the design the readings sit on the model
TCP, so ``w = f(q, 0) - t``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from multical.identify.parameters import default_error_mask, physical_scale
from multical.kinematics.mdh import tcp_jacobian

Array = NDArray[np.float64]


def pose_columns(w_base_mm: Array) -> Array:
    """(..., 3, 6) derivative of the residual by the W pose (omega rad, v mm), for readings at
    ``w_base_mm`` (..., 3) = R p_W in base axes, mm."""
    w = np.asarray(w_base_mm, dtype=float)
    cols = np.zeros((*w.shape, 6))
    w0, w1, w2 = w[..., 0], w[..., 1], w[..., 2]
    cols[..., 0, 1], cols[..., 0, 2] = -w2, w1  # [w]_x
    cols[..., 1, 0], cols[..., 1, 2] = w2, -w0
    cols[..., 2, 0], cols[..., 2, 1] = -w1, w0
    cols[..., 0, 3] = cols[..., 1, 4] = cols[..., 2, 5] = -1.0
    return cols


def design_jacobian(
    tcp_mdh: Array,
    q_rad: Array,
    *,
    t_base_W_mm: Array | None = None,
    w_base_mm: Array | None = None,
    mask: NDArray[np.bool_] | None = None,
    scaled: bool = True,
) -> Array:
    """(n, 3, k + 6) design Jacobian: the selected errors, then the W pose.

    tcp_mdh : (N, 5) TCP model; q_rad : (n, N) joints, rad; mask : (5N,) errors (default: the
    minimal set). The pose columns are taken at ``w_base_mm`` (n, 3) if given, else at the
    model TCP minus ``t_base_W_mm`` (3,) (the readings fitting exactly). ``scaled`` divides by
    ``physical_scale`` (TCP mm per mm of parameter, angles as arc at 1 m).
    """
    m = np.asarray(tcp_mdh, dtype=float)
    flat = default_error_mask(m).ravel() if mask is None else np.asarray(mask, bool).ravel()
    p, J = tcp_jacobian(m, np.atleast_2d(np.asarray(q_rad, dtype=float)))
    if w_base_mm is None:
        if t_base_W_mm is None:
            raise ValueError("design_jacobian needs w_base_mm or t_base_W_mm")
        w_base_mm = p - np.asarray(t_base_W_mm, dtype=float)
    G = np.concatenate([J[:, :, flat], pose_columns(w_base_mm)], axis=-1)
    return G / physical_scale(flat) if scaled else G
