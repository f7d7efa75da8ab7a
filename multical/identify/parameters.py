"""Which MDH errors a position-only measurement can identify, and how they are scaled.

The default set is minimal and complete for point measurements (Everett & Hollerbach: for N
revolute joints, 4N + 3 parameters including the 6 of the device pose): start from
(theta, d, a, alpha) on every link, then

- drop theta_1 and d_1: a turn about and a shift along the base z axis is a change of the
  device pose ``T_base_W``, which is identified with the errors;
- for consecutive joint axes that are parallel (Hayati), add beta_i and drop d_{i+1}: with
  parallel axes the common normal is undefined, d_{i+1} duplicates d_i, and beta carries the
  small non-parallelism;
- drop alpha_N and beta_N: they turn the last frame about its own origin, the TCP.

For the Staubli TX90 with the rod this is exactly the 21 errors of Table 2 of the paper.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from multical.kinematics.mdh import ALPHA, BETA, COLUMNS, THETA, D

Array = NDArray[np.float64]

PARALLEL_AXES_TOL_DEG = 5.0
"""Consecutive joint axes closer than this to parallel get beta instead of the next d."""
ANGLE_SCALE_MM = 1000.0
"""Characteristic length (mm) turning angular parameters into lengths for observability and
conditioning: one radian counts as the arc it sweeps at 1 m, about the TX90's reach."""

POSE_NAMES = ("W_rx", "W_ry", "W_rz", "W_tx", "W_ty", "W_tz")
"""The 6D pose of W: a small rotation vector (rad) applied on the left of ``R_base_W`` and a
translation (mm) added to ``t_base_W``."""


def axes_parallel(mdh: Array, tol_deg: float = PARALLEL_AXES_TOL_DEG) -> NDArray[np.bool_]:
    """(N,) True where joint axis i (z_{i-1}) is parallel to z_i: |cos(alpha) cos(beta)| ~ 1."""
    m = np.asarray(mdh, dtype=float)
    cos_angle = np.abs(np.cos(m[:, ALPHA]) * np.cos(m[:, BETA]))
    return cos_angle > np.cos(np.deg2rad(tol_deg))


def default_error_mask(tcp_mdh: Array) -> NDArray[np.bool_]:
    """(N, 5) True for the MDH errors identified by default (module doc). tcp_mdh : (N, 5)."""
    m = np.asarray(tcp_mdh, dtype=float)
    # Only the parallel-axes pattern matters: cache on it, and on the table (this runs on
    # every solve; the test costs more than the lookup).
    return _default_mask_of(m.tobytes(), m.shape).copy()


@lru_cache(maxsize=64)
def _default_mask_of(mdh_bytes: bytes, shape: tuple[int, ...]) -> NDArray[np.bool_]:
    m = np.frombuffer(mdh_bytes).reshape(shape)
    return _default_mask(tuple(axes_parallel(m).tolist()))


@lru_cache(maxsize=64)
def _default_mask(parallel: tuple[bool, ...]) -> NDArray[np.bool_]:
    N = len(parallel)
    mask = np.zeros((N, 5), dtype=bool)
    mask[:, [THETA, D, 2, ALPHA]] = True
    mask[0, [THETA, D]] = False
    for i in range(N - 1):
        if parallel[i]:
            mask[i, BETA] = True
            mask[i + 1, D] = False
    mask[N - 1, [ALPHA, BETA]] = False
    return mask


def error_names(n_links: int) -> list[str]:
    """Names of the flattened error vector: ``dtheta1, dd1, da1, dalpha1, dbeta1, dtheta2 ...``."""
    return list(_error_names(n_links))


@lru_cache(maxsize=16)
def _error_names(n_links: int) -> tuple[str, ...]:
    return tuple(f"d{col}{i + 1}" for i in range(n_links) for col in COLUMNS)


def is_angle(n_links: int) -> NDArray[np.bool_]:
    """(5N,) True for angular parameters (theta, alpha, beta), which are in radians."""
    return np.tile(np.array([True, False, False, True, True]), n_links)


def physical_scale(flat_mask: NDArray[np.bool_], with_pose: bool = True) -> Array:
    """Multipliers turning parameters into comparable lengths: ANGLE_SCALE_MM for angles, 1 for mm.

    ``delta * physical_scale`` is a parameter step in mm (angles as arc at the characteristic
    length), and column j of ``J / physical_scale`` is the TCP motion (mm) per such mm. Used
    for observability indices and step tolerances.
    """
    return _physical_scale(flat_mask.tobytes(), flat_mask.size, with_pose).copy()


@lru_cache(maxsize=64)
def _physical_scale(mask_bytes: bytes, size: int, with_pose: bool) -> Array:
    flat_mask = np.frombuffer(mask_bytes, dtype=bool, count=size)
    s = np.where(is_angle(size // 5), ANGLE_SCALE_MM, 1.0)[flat_mask]
    if with_pose:
        s = np.concatenate([s, [ANGLE_SCALE_MM] * 3, [1.0] * 3])
    return s
