"""Hayati modified Denavit-Hartenberg (MDH) kinematics, vectorised over configurations.

Link transform (docs/conventions.md)::

    T_{i-1,i}(q_i) = Rz(theta_i + q_i) Tz(d_i) Tx(a_i) Rx(alpha_i) Ry(beta_i)

An MDH table is an array ``mdh`` of shape (N, 5) with columns
``theta_rad, d_mm, a_mm, alpha_rad, beta_rad`` (the ``COLUMNS`` below), one row per link.
Joint i turns about the z axis of frame i-1. The TCP is the origin of frame N (the rod is
folded into link N's ``d`` and ``a``, see :mod:`multical.robots.rod`).

Parameter vectors over a table are flattened link-major: index ``5 * link + column``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

COLUMNS = ("theta", "d", "a", "alpha", "beta")
"""Column order of an MDH table; theta/alpha/beta in rad, d/a in mm."""
THETA, D, A, ALPHA, BETA = range(5)


class Chain(NamedTuple):
    """Frames of one evaluation, stored component-major for speed.

    ``frames`` (N+1, 3, n, 4): for frame i (0 = base, N = TCP frame), row component r and
    configuration j, the base-frame x, y, z axes and origin (mm) as the last axis 0..3.
    ``rotated`` (N, 3, n, 4): for link i the frame ``T_{base,i-1} Rz(theta_i + q_i)``; its
    x axis (last index 0) is the direction of ``a_i`` and the axis of ``alpha_i``.
    """

    frames: Array
    rotated: Array

    @property
    def tcp_base(self) -> Array:
        """(n, 3) TCP in the base frame, mm."""
        return self.frames[-1, :, :, 3].T

    @property
    def x_mid(self) -> Array:
        """(N, 3, n) x axis after ``Rz(theta_i + q_i)`` of each link."""
        return self.rotated[..., 0]


def _as_joints(mdh: Array, q_rad: ArrayLike) -> Array:
    q = np.asarray(q_rad, dtype=float)
    if q.ndim == 1:
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != mdh.shape[0]:
        raise ValueError(
            f"q_rad has shape {q.shape}; expected (n, {mdh.shape[0]}) joint angles in radians"
        )
    return q


def _link_constants(mdh: Array) -> Array:
    """(N, 4, 4) constant part ``Tz(d) Tx(a) Rx(alpha) Ry(beta)`` of each link: entry [k, j] is
    the weight of old column k (x, y, z, origin) in new column j."""
    N = mdh.shape[0]
    ca, sa = np.cos(mdh[:, ALPHA]), np.sin(mdh[:, ALPHA])
    cb, sb = np.cos(mdh[:, BETA]), np.sin(mdh[:, BETA])
    C = np.zeros((N, 4, 4))
    C[:, 0, 0], C[:, 1, 0], C[:, 2, 0] = cb, sa * sb, -ca * sb
    C[:, 1, 1], C[:, 2, 1] = ca, sa
    C[:, 0, 2], C[:, 1, 2], C[:, 2, 2] = sb, -sa * cb, ca * cb
    C[:, 0, 3], C[:, 2, 3], C[:, 3, 3] = mdh[:, A], mdh[:, D], 1.0
    return C


def _propagate(mdh: Array, q_rad: ArrayLike, keep_all: bool) -> tuple[Array, Array | None]:
    """Walk the chain; return every frame and rotated frame, or just the last frame.

    Per link: ``T_prev Rz(theta)`` mixes only the x and y columns, ``x' + i y' =
    exp(-i theta) (x + i y)``, one complex multiply over all configurations (the x and y
    columns are adjacent in memory, so they view as one complex column); then the constant
    ``Tz Tx Rx Ry`` is one GEMM over all configurations and columns at once.
    """
    mdh = np.asarray(mdh, dtype=float)
    q = _as_joints(mdh, q_rad)
    n, N = q.shape
    phase = np.exp(-1j * (q.T + mdh[:, THETA, None]))  # (N, n)
    C = _link_constants(mdh)
    n_frames = N + 1 if keep_all else 2  # just the last frame: two buffers, ping-pong
    frames = np.empty((n_frames, 3, n, 4))
    frames[0] = 0.0
    frames[0, 0, :, 0] = frames[0, 1, :, 1] = frames[0, 2, :, 2] = 1.0
    rotated = np.empty((N if keep_all else 1, 3, n, 4))
    # Views made once: (x + i y, z + i origin) as complex columns, and (3n, 4) for the GEMM.
    frames_c, rotated_c = frames.view(np.complex128), rotated.view(np.complex128)
    frames_2d, rotated_2d = frames.reshape(n_frames, 3 * n, 4), rotated.reshape(-1, 3 * n, 4)
    for i in range(N):
        cur, nxt = (i, i + 1) if keep_all else (i % 2, (i + 1) % 2)
        r = i if keep_all else 0
        np.multiply(phase[i], frames_c[cur, :, :, 0], out=rotated_c[r, :, :, 0])
        rotated_c[r, :, :, 1] = frames_c[cur, :, :, 1]
        np.matmul(rotated_2d[r], C[i], out=frames_2d[nxt])
    if keep_all:
        return frames, rotated
    return frames[N % 2][None], None


def chain(mdh: ArrayLike, q_rad: ArrayLike) -> Chain:
    """All link frames in the base frame (what the Jacobian needs).

    mdh : (N, 5) MDH table (see module doc); q_rad : (n, N) joint angles, rad.
    """
    frames, rotated = _propagate(np.asarray(mdh, dtype=float), q_rad, keep_all=True)
    assert rotated is not None
    return Chain(frames, rotated)


def fk_pose(mdh: ArrayLike, q_rad: ArrayLike) -> Array:
    """TCP frame ``T_base_tcp`` (frame N). mdh : (N, 5); q_rad : (n, N) -> (n, 4, 4), mm."""
    last = _propagate(np.asarray(mdh, dtype=float), q_rad, keep_all=False)[0][0]  # (3, n, 4)
    T = np.zeros((last.shape[1], 4, 4))
    T[:, :3, :] = np.transpose(last, (1, 0, 2))
    T[:, 3, 3] = 1.0
    return T


def fk_frames(mdh: ArrayLike, q_rad: ArrayLike) -> Array:
    """Homogeneous frames ``T_base_i``, i = 1..N. mdh : (N, 5); q_rad : (n, N) -> (n, N, 4, 4)."""
    fr = chain(mdh, q_rad).frames[1:]  # (N, 3 rows, n, 4 cols)
    N, _, n, _ = fr.shape
    T = np.zeros((n, N, 4, 4))
    T[..., :3, :] = np.transpose(fr, (2, 0, 1, 3))
    T[..., 3, 3] = 1.0
    return T


def fk_tcp(mdh: ArrayLike, q_rad: ArrayLike) -> Array:
    """TCP (origin of frame N) in the base frame. mdh : (N, 5); q_rad : (n, N) -> (n, 3), mm."""
    return _propagate(np.asarray(mdh, dtype=float), q_rad, keep_all=False)[0][0, :, :, 3].T


def _cross(a: Array, b: Array) -> Array:
    """Cross product over axis -2 of component-major arrays (..., 3, n)."""
    # np.broadcast_shapes costs a few us of Python: skip it for the usual equal shapes.
    out = np.empty(a.shape if a.shape == b.shape else np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0, :], a[..., 1, :], a[..., 2, :]
    b0, b1, b2 = b[..., 0, :], b[..., 1, :], b[..., 2, :]
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0, :])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1, :])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2, :])
    return out


def jacobian_from_chain(ch: Chain) -> Array:
    """Analytic TCP Jacobian (5N, 3, n), component-major, from an evaluated chain.

    Row ``5 * link + column`` is the derivative of the TCP (mm) by that MDH parameter
    (mm/rad for theta, alpha, beta; mm/mm for d, a). See :func:`tcp_jacobian`.
    """
    fr = ch.frames
    N = fr.shape[0] - 1
    n = fr.shape[2]
    origins = fr[..., 3]  # (N+1, 3, n)
    p = origins[N]
    z_prev = fr[:N, :, :, 2]  # joint axis of link i: z of frame i-1
    y_cur = fr[1:, :, :, 1]  # axis of beta_i: Ry comes last, so it is frame i's own y axis
    x_mid = ch.x_mid
    J = np.empty((N, 5, 3, n))
    axes = np.concatenate([z_prev, x_mid, y_cur])
    lever_cur = p - origins[1:]
    levers = np.concatenate([p - origins[:N], lever_cur, lever_cur])
    rot = _cross(axes, levers)
    J[:, THETA] = rot[:N]
    J[:, D] = z_prev
    J[:, A] = x_mid
    J[:, ALPHA] = rot[N : 2 * N]
    J[:, BETA] = rot[2 * N :]
    return J.reshape(5 * N, 3, n)


def tcp_jacobian(mdh: ArrayLike, q_rad: ArrayLike) -> tuple[Array, Array]:
    """TCP position and its analytic Jacobian with respect to every MDH parameter.

    mdh : (N, 5); q_rad : (n, N).
    Returns ``p_base`` (n, 3) mm and ``J`` (n, 3, 5N): column ``5 * link + column`` is the
    derivative of the TCP (mm) by that parameter (mm/rad or mm/mm). The joint Jacobian is
    ``J[:, :, THETA::5]`` (a joint angle enters exactly like its theta offset).

    Derivation: theta_i turns the distal chain about z_{i-1} through o_{i-1}; d_i and a_i
    translate along z_{i-1} and the intermediate x axis; alpha_i and beta_i turn it about that
    x axis and about y_i through o_i. A turn about unit axis u through c moves p by u x (p - c).
    """
    ch = chain(mdh, q_rad)
    return ch.tcp_base, np.transpose(jacobian_from_chain(ch), (2, 1, 0))


def parameter_names(n_links: int) -> list[str]:
    """Names of the flattened MDH parameters: ``theta1, d1, a1, alpha1, beta1, theta2, ...``."""
    return [f"{col}{i + 1}" for i in range(n_links) for col in COLUMNS]


def mdh_from_rows(rows: list[dict[str, float]]) -> Array:
    """MDH table (N, 5) in mm/rad from rows ``{theta_deg, d_mm, a_mm, alpha_deg, beta_deg}``."""
    return np.array(
        [
            [
                np.deg2rad(r["theta_deg"]),
                r["d_mm"],
                r["a_mm"],
                np.deg2rad(r["alpha_deg"]),
                np.deg2rad(r.get("beta_deg", 0.0)),
            ]
            for r in rows
        ],
        dtype=float,
    )


def mdh_to_rows(mdh: ArrayLike) -> list[dict[str, float]]:
    """Inverse of :func:`mdh_from_rows`: rows in mm and degrees for files and the API."""
    m = np.asarray(mdh, dtype=float)
    return [
        {
            "theta_deg": float(np.rad2deg(r[THETA])),
            "d_mm": float(r[D]),
            "a_mm": float(r[A]),
            "alpha_deg": float(np.rad2deg(r[ALPHA])),
            "beta_deg": float(np.rad2deg(r[BETA])),
        }
        for r in m
    ]
