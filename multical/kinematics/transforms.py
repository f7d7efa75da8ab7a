"""Rigid transforms: rotations, homogeneous matrices, exp/log on SO(3), point-set registration.

Conventions (docs/conventions.md): ``T_a_b`` maps coordinates in frame ``b`` to frame ``a``;
``T_a_c = T_a_b @ T_b_c``. Lengths in mm, angles in radians. Every function accepts batches:
leading axes ``(...)`` broadcast.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def skew(v: ArrayLike) -> Array:
    """Cross-product matrix. v : (..., 3) -> (..., 3, 3) with ``skew(v) @ w == cross(v, w)``."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


def rot_x(angle_rad: ArrayLike) -> Array:
    """Rotation about x. angle_rad : (...) -> (..., 3, 3)."""
    a = np.asarray(angle_rad, dtype=float)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2
    )


def rot_y(angle_rad: ArrayLike) -> Array:
    """Rotation about y. angle_rad : (...) -> (..., 3, 3)."""
    a = np.asarray(angle_rad, dtype=float)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2
    )


def rot_z(angle_rad: ArrayLike) -> Array:
    """Rotation about z. angle_rad : (...) -> (..., 3, 3)."""
    a = np.asarray(angle_rad, dtype=float)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2
    )


def exp_so3(omega_rad: ArrayLike) -> Array:
    """Rotation matrix of a rotation vector (Rodrigues). omega_rad : (..., 3) -> (..., 3, 3)."""
    w = np.asarray(omega_rad, dtype=float)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = skew(w)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def log_so3(R: ArrayLike) -> Array:
    """Rotation vector of a rotation matrix, the inverse of :func:`exp_so3` (angle in [0, pi]).

    R : (..., 3, 3) -> (..., 3), radians. The angle comes from ``atan2(|v| / 2, (tr - 1) / 2)``
    (v the antisymmetric part), accurate over the whole range; beyond pi/2 the axis comes from
    the symmetric part, which stays well conditioned where v vanishes near pi.
    """
    R = np.asarray(R, dtype=float)
    v = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    vnorm = np.linalg.norm(v, axis=-1)
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    theta = np.arctan2(vnorm / 2.0, cos)
    small = theta < 1e-8
    # theta / (2 sin theta) = theta / |v|; its series near 0 avoids 0/0.
    scale = np.where(small, 0.5 + theta**2 / 12.0, theta / np.where(small, 1.0, vnorm))
    w = scale[..., None] * v
    wide = theta > np.pi / 2
    if np.any(wide):
        # u u^T = (S - cos I) / (1 - cos) with S the symmetric part; take the best column.
        S = (R + np.swapaxes(R, -1, -2)) / 2.0 - cos[..., None, None] * np.eye(3)
        col = np.argmax(np.diagonal(S, axis1=-2, axis2=-1), axis=-1)
        axis = np.take_along_axis(S, col[..., None, None].repeat(3, -1), -2)[..., 0, :]
        norm = np.linalg.norm(axis, axis=-1, keepdims=True)
        # Small angles in the same batch have S ~ 0; their axis is unused (np.where below).
        axis = axis / np.where(norm > 0, norm, 1.0)
        axis = axis * np.where(np.sum(axis * v, -1, keepdims=True) < 0, -1.0, 1.0)
        w = np.where(wide[..., None], theta[..., None] * axis, w)
    return w


def from_rpy_rad(rpy_rad: ArrayLike) -> Array:
    """Rotation from roll-pitch-yaw about fixed x, y, z: ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``.

    rpy_rad : (..., 3) -> (..., 3, 3).
    """
    r = np.asarray(rpy_rad, dtype=float)
    return rot_z(r[..., 2]) @ rot_y(r[..., 1]) @ rot_x(r[..., 0])


def make_T(R: ArrayLike, t: ArrayLike) -> Array:
    """Homogeneous transform from rotation (..., 3, 3) and translation (..., 3) -> (..., 4, 4)."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    # np.broadcast_shapes costs several us of Python; one transform (the common call) skips it.
    shape = () if R.ndim == 2 and t.ndim == 1 else np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros((*shape, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def inv_T(T: ArrayLike) -> Array:
    """Inverse of a rigid transform: ``inv_T(T_a_b) == T_b_a``. T : (..., 4, 4)."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    return make_T(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def apply_T(T: ArrayLike, p: ArrayLike) -> Array:
    """Apply a rigid transform to points. T : (..., 4, 4) (a in b), p : (..., 3) in b -> in a."""
    T = np.asarray(T, dtype=float)
    p = np.asarray(p, dtype=float)
    return np.einsum("...ij,...j->...i", T[..., :3, :3], p) + T[..., :3, 3]


def nearest_rotation(M: ArrayLike) -> Array:
    """The rotation closest to M in the Frobenius norm, ``(M M^T)^(-1/2) M`` (digest Eq. 5).

    Computed by SVD (``U V^T``, with the sign fixed so det = +1), which is the same matrix for a
    non-singular M and stays defined when M is rank-deficient. M : (..., 3, 3).
    """
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


def _det3(M: Array) -> float:
    """Determinant of one (3, 3) matrix in Python floats (np.linalg.det's overhead is ~10x)."""
    (a, b, c), (d, e, f), (g, h, i) = M.tolist()
    return float(a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g))


def kabsch(p_from: ArrayLike, p_to: ArrayLike, weights: ArrayLike | None = None) -> Array:
    """Best rigid transform ``T_to_from`` minimising ``sum w |T p_from - p_to|^2`` (Kabsch/SVD).

    p_from, p_to : (n, 3) corresponding points in the two frames, mm; weights : (n,) or None.
    Returns (4, 4). Needs three non-collinear points.
    """
    a = np.asarray(p_from, dtype=float)
    b = np.asarray(p_to, dtype=float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(
            f"kabsch needs two (n, 3) arrays of equal shape, got {a.shape} and {b.shape}"
        )
    if weights is None:
        n = len(a)  # the means as ndarray.mean computes them, without its Python wrapper
        ca, cb = np.add.reduce(a, axis=0) / n, np.add.reduce(b, axis=0) / n
        H = (a - ca).T @ (b - cb)
    else:
        w = np.asarray(weights, dtype=float)
        w = w / w.sum()
        ca, cb = w @ a, w @ b
        H = ((a - ca) * w[:, None]).T @ (b - cb)
    U, _, Vt = np.linalg.svd(H)
    R = Vt.T @ U.T
    if _det3(R) < 0:  # a reflection fits better: flip the weakest axis
        Vt[2] *= -1.0
        R = Vt.T @ U.T
    T = np.zeros((4, 4))
    T[:3, :3] = R
    T[:3, 3] = cb - R @ ca
    T[3, 3] = 1.0
    return T
