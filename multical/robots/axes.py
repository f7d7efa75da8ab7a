"""A serial chain given by its joint axes at q = 0, turned into this project's Hayati MDH table.

Any revolute chain is fixed by where its joint axes are at the zero configuration (a point and
a direction each, the direction signed: a positive joint value turns right-handed about it)
and where its flange is: ``T(q) = exp(q_1 [u_1]) ... exp(q_N [u_N]) T(0)``. Two chains with
the same axes and the same zero flange pose have the same forward kinematics at every q. So a
URDF (joint origins with any rpy, fixed joints between) or a DH table of any convention is
converted by computing these axes and building MDH frames on them:

- frame ``i - 1`` has its z axis along joint i's axis, signed like it, so the MDH joint
  coordinate is the source's joint value (no sign flips, offsets go into ``theta``);
- frame 0 is the base frame itself when axis 1 is the base z axis through the base origin,
  else a fixed base frame ``T_base_frame0`` (origin: the point of axis 1 nearest the base
  origin, x: the base x axis projected across axis 1);
- consecutive axes more than ``PARALLEL_DEG`` apart get the standard common normal
  (``Rz(theta) Tz(d) Tx(a) Rx(alpha)``, beta = 0; ``a >= 0`` along the normal, or
  ``x = u_i x u_{i+1}`` where the axes meet); near-parallel ones (within ``PARALLEL_DEG``,
  also anti-parallel) get Hayati's ``d = 0`` and a ``beta``: frame i sits where axis i+1
  crosses the plane through frame i-1 normal to axis i (the common normal's foot runs away as
  ``1 / sin(angle)`` there, which is why DH is ill-conditioned on parallel axes);
- link N reaches the flange origin with ``Rz(theta) Tz(d) Tx(a)`` (alpha_N = beta_N = 0, so
  frame N's z axis is the last joint axis: the rod is described in it); the rest of the
  flange's orientation, if any, is the fixed ``T_frameN_flange``.

Each frame is propagated from the parameters just found (not from the input geometry), so the
table reproduces the chain to round-off and a table converted twice comes back the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from multical.kinematics.transforms import make_T, rot_x, rot_y, rot_z

Array = NDArray[np.float64]

PARALLEL_DEG = 5.0
"""Consecutive joint axes closer than this to parallel (or anti-parallel) get a Hayati beta.
Beyond it the common normal's foot lies at most ``offset / sin(5 deg)`` (11.5 offsets) along
the axis; industrial arms have consecutive axes either parallel or at right angles, so both
sides of the threshold are far from any real robot."""
COINCIDENT_MM = 1e-10
"""Distances below this (mm) count as zero: axes meet, the flange is on the axis."""


@dataclass(frozen=True)
class AxisChain:
    """A revolute chain at q = 0 in the base frame.

    points_mm : (N, 3) a point on each joint axis, mm; directions : (N, 3) the signed axis
    directions (normalised here); T_base_flange : (4, 4) the flange at q = 0, mm.
    """

    points_mm: Array
    directions: Array
    T_base_flange: Array


@dataclass(frozen=True)
class MDHModel:
    """mdh : (N, 5) Hayati table; T_base_frame0, T_frameN_flange : (4, 4), mm."""

    mdh: Array
    T_base_frame0: Array
    T_frameN_flange: Array


def _unit(v: Array) -> Array:
    return v / np.linalg.norm(v)


def _angle_about(u: Array, x_from: Array, x_to: Array) -> float:
    """Signed angle turning x_from to x_to about u (both perpendicular to u), rad, in
    (-pi, pi]: a half turn is always +pi, so converting twice gives the same table."""
    angle = float(np.arctan2(np.cross(x_from, x_to) @ u, x_from @ x_to))
    return np.pi if angle < -np.pi + 1e-12 else angle


def _perpendicular(u: Array, candidates: Array) -> Array:
    """The first candidate column with a usable part across u, projected and normalised."""
    for c in candidates.T:
        p = c - (c @ u) * u
        if np.linalg.norm(p) > 1e-3:
            return _unit(p)
    raise ValueError("no candidate axis across u")  # unreachable for an orthonormal basis


def base_frame(point_mm: Array, u: Array) -> Array:
    """MDH frame 0 on axis 1 (module doc), (4, 4) in the base frame, mm."""
    o = point_mm - (point_mm @ u) * u
    if np.linalg.norm(o) < COINCIDENT_MM:
        o = np.zeros(3)
    if np.allclose(u, [0.0, 0.0, 1.0], rtol=0.0, atol=1e-15) and not o.any():
        return np.eye(4)
    x = _perpendicular(u, np.eye(3))
    return make_T(np.column_stack([x, np.cross(u, x), u]), o)


def _link(T_prev: Array, point_mm: Array, u_next: Array) -> Array:
    """theta, d, a, alpha, beta of the link from frame T_prev (z = this joint's axis) to the
    frame on the next axis (point_mm, u_next), both in the base frame."""
    R, o = T_prev[:3, :3], T_prev[:3, 3]
    u, x_prev = R[:, 2], R[:, 0]
    s = np.linalg.norm(np.cross(u, u_next))
    if s < np.sin(np.deg2rad(PARALLEL_DEG)):
        t = ((o - point_mm) @ u) / (u_next @ u)
        v = point_mm + t * u_next - o
        v -= (v @ u) * u
        a = float(np.linalg.norm(v))
        x = v / a if a > COINCIDENT_MM else x_prev
        if a <= COINCIDENT_MM:
            a = 0.0
        theta = _angle_about(u, x_prev, x)
        c = np.array([x, np.cross(u, x), u]) @ u_next
        beta = float(np.arcsin(np.clip(c[0], -1.0, 1.0)))
        alpha = float(np.arctan2(0.0 - c[1], c[2]))
        alpha = np.pi if alpha < -np.pi + 1e-12 else alpha
        return np.array([theta, 0.0, a, alpha, beta])
    w0 = o - point_mm
    b, dd, e = u @ u_next, u @ w0, u_next @ w0
    t_i = (b * e - dd) / (1.0 - b * b)
    t_j = (e - b * dd) / (1.0 - b * b)
    normal = point_mm + t_j * u_next - (o + t_i * u)
    # x along u x u_next exactly (a tiny normal's own direction is round-off), pointing from
    # axis i to axis i + 1 where they do not meet
    x = _unit(np.cross(u, u_next))
    a = float(normal @ x)
    if a < 0.0:
        x, a = -x, -a
    if a <= COINCIDENT_MM:
        x, a = _unit(np.cross(u, u_next)), 0.0
    theta = _angle_about(u, x_prev, x)
    alpha = _angle_about(x, u, u_next - (u_next @ x) * x)
    return np.array([theta, float(t_i), a, alpha, 0.0])


def _last_link(T_prev: Array, T_base_flange: Array) -> Array:
    R, o = T_prev[:3, :3], T_prev[:3, 3]
    u, x_prev = R[:, 2], R[:, 0]
    v = T_base_flange[:3, 3] - o
    d = float(v @ u)
    r = v - d * u
    a = float(np.linalg.norm(r))
    if a > COINCIDENT_MM:
        x = r / a
    else:
        x, a = _perpendicular(u, T_base_flange[:3, :3]), 0.0
    return np.array([_angle_about(u, x_prev, x), d, a, 0.0, 0.0])


def link_transform(row: Array) -> Array:
    """(4, 4) ``Rz(theta) Tz(d) Tx(a) Rx(alpha) Ry(beta)`` of one MDH row at q = 0, mm."""
    theta, d, a, alpha, beta = row
    R_z = rot_z(theta)
    return make_T(R_z @ rot_x(alpha) @ rot_y(beta), R_z @ np.array([a, 0.0, d]))


def mdh_from_axes(chain: AxisChain) -> MDHModel:
    """The Hayati MDH model of a revolute chain (module doc)."""
    p = np.asarray(chain.points_mm, dtype=float)
    u = np.asarray(chain.directions, dtype=float)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    N = len(p)
    T0 = base_frame(p[0], u[0])
    T = T0
    rows = []
    for i in range(N):
        if i < N - 1:
            row = _link(T, p[i + 1], u[i + 1])
        else:
            row = _last_link(T, np.asarray(chain.T_base_flange, dtype=float))
        rows.append(row)
        T = T @ link_transform(row)
    T_tool = np.linalg.inv(T) @ chain.T_base_flange
    T_tool[3] = [0.0, 0.0, 0.0, 1.0]
    return MDHModel(np.array(rows), T0, T_tool)


def axes_from_mdh(
    mdh: Array, T_base_frame0: Array | None = None, T_frameN_flange: Array | None = None
) -> AxisChain:
    """The axes of an MDH model at q = 0 (the inverse direction, for tests and DH import)."""
    T = np.eye(4) if T_base_frame0 is None else np.asarray(T_base_frame0, dtype=float)
    points, dirs = [], []
    for row in np.asarray(mdh, dtype=float):
        points.append(T[:3, 3].copy())
        dirs.append(T[:3, 2].copy())
        T = T @ link_transform(row)
    flange = T if T_frameN_flange is None else T @ T_frameN_flange
    return AxisChain(np.array(points), np.array(dirs), flange)


def snap_identity(T: Array) -> Array:
    """The identity where T is it to round-off (so a plain chain stores no extra frame)."""
    return np.eye(4) if np.allclose(T, np.eye(4), rtol=0.0, atol=1e-12) else T
