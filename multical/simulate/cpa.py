"""Circle point analysis (CPA; Cho et al. 2019), simulated and identified.

Each joint in turn is rotated alone from a home configuration while a tracker measures the
ball; a plane and a circle are fitted to each joint's points, giving the joint's axis (the
plane normal through the circle centre) in the tracker frame. The MDH parameters then come
from the axes: we fit the model's axes to the measured ones by least squares over the point
error set and the tracker pose. Residuals per joint i, at the home configuration:

- direction: ``z_{i-1}(e) - R n_i`` (unit vectors, scaled to mm at ``ANGLE_SCALE_MM``);
- centre: the model's circle centre, the foot of the ball on axis i,
  ``c_i(e) = o + z z^T (p - o)``, against ``R c_i + t``;

plus the ball at home against its measurement. The model's limits: the circle fit ignores
the joint readings, so joint noise on the held joints bends the circles unmodelled, and the
fitted axes condense the data before identification (information is lost, not averaged).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from multical.identify.parameters import ANGLE_SCALE_MM, default_error_mask, physical_scale
from multical.kinematics.mdh import chain, jacobian_from_chain
from multical.kinematics.transforms import apply_T, inv_T, kabsch
from multical.simulate.methods import (
    Identified,
    MethodNoise,
    _actual,
    _cross_matrix,
    _noisy,
    _pose_columns,
    _with_errors,
    default_T_base_tracker,
    levenberg_marquardt,
    rotation_jacobian,
)
from multical.simulate.robot import VirtualRobot

Array = NDArray[np.float64]

CPA_HOME_DEG = np.array([10.0, -20.0, 70.0, 20.0, 45.0, 0.0])
"""Home configuration of the sweeps: arm forward, wrist bent so axes 4 and 6 are apart."""
CPA_SWEEP_DEG = np.array([60.0, 40.0, 40.0, 60.0, 45.0, 90.0])
"""Half range of each joint's sweep about home, deg."""


def fit_circle(points_mm: Array) -> tuple[Array, Array, float]:
    """Plane and circle through points (m, 3), mm: centre (3,), unit normal (3,), radius mm.

    The normal is oriented so the points turn counter-clockwise about it in their order.
    """
    c0 = points_mm.mean(0)
    _, _, Vt = np.linalg.svd(points_mm - c0)
    u, v, n = Vt
    xy = np.column_stack([(points_mm - c0) @ u, (points_mm - c0) @ v])
    A = np.column_stack([2 * xy, np.ones(len(xy))])
    sol = np.linalg.lstsq(A, (xy**2).sum(1), rcond=None)[0]
    centre = c0 + sol[0] * u + sol[1] * v
    radius = float(np.sqrt(sol[2] + sol[0] ** 2 + sol[1] ** 2))
    turn = np.cross(points_mm[:-1] - centre, points_mm[1:] - centre).sum(0)
    return centre, (n if turn @ n > 0 else -n), radius


def cpa_configurations(n_per_joint: int, n_joints: int = 6) -> tuple[Array, NDArray[np.int64]]:
    """(6 m + 1, N) joints, rad: each joint swept alone about home, then home itself; and the
    swept joint of each row (-1 for home)."""
    home = np.deg2rad(CPA_HOME_DEG[:n_joints])
    rows, which = [], []
    for i in range(n_joints):
        for a in np.linspace(-1.0, 1.0, n_per_joint) * np.deg2rad(CPA_SWEEP_DEG[i]):
            q = home.copy()
            q[i] += a
            rows.append(q)
            which.append(i)
    rows.append(home)
    which.append(-1)
    return np.array(rows), np.array(which, dtype=np.int64)


def _axis_jacobians(mdh: Array, home: Array) -> tuple[Array, Array, Array, Array, Array, Array]:
    """At home: joint axes z (N, 3), origins o (N, 3), their Jacobians (N, 3, 5N), and the
    ball p (3,) with its Jacobian (3, 5N). Axis i is z of frame i, turned by links <= i only."""
    ch = chain(mdh, home[None])
    N = mdh.shape[0]
    fr = ch.frames[:, :, 0, :]  # (N+1, 3, 4)
    z = fr[:N, :, 2]
    o = fr[:N, :, 3]
    Jw_all = rotation_jacobian(ch)[0]  # (3, 5N)
    Jz = np.zeros((N, 3, 5 * N))
    Jo = np.zeros((N, 3, 5 * N))
    for i in range(1, N):  # frame i moves with links 1..i (columns < 5 i)
        Jz[i, :, : 5 * i] = -_cross_matrix(z[i]) @ Jw_all[:, : 5 * i]
        sub = chain(mdh[:i], home[None, :i])
        Jo[i, :, : 5 * i] = jacobian_from_chain(sub)[:, :, 0].T
    p = ch.tcp_base[0]
    Jp = jacobian_from_chain(ch)[:, :, 0].T
    return z, o, Jz, Jo, p, Jp


def identify_cpa(
    virtual: VirtualRobot,
    n_per_joint: int,
    noise: MethodNoise,
    rng: np.random.Generator,
    T_base_tracker: Array | None = None,
) -> Identified:
    """Sweep each joint alone (``n_per_joint`` points), fit circles, fit the model's axes."""
    T = default_T_base_tracker() if T_base_tracker is None else T_base_tracker
    nominal = virtual.nominal_tcp_mdh
    N = nominal.shape[0]
    q, which = cpa_configurations(n_per_joint, N)
    ball = virtual.ball_base_mm(_actual(q, noise, rng))
    meas = _noisy(apply_T(inv_T(T), ball), noise.sigma1_mm, rng)
    circles = [fit_circle(meas[which == i]) for i in range(N)]
    c_meas = np.array([c[0] for c in circles])
    n_meas = np.array([c[1] for c in circles])
    p_home = meas[which == -1][0]
    home = q[which == -1][0]
    mask = default_error_mask(nominal).ravel()
    sel = np.flatnonzero(mask)
    k = len(sel)
    L = ANGLE_SCALE_MM

    def fun(e: Array, R: Array, t: Array) -> tuple[Array, Array]:
        z, o, Jz, Jo, p, Jp = _axis_jacobians(_with_errors(nominal, sel, e), home)
        lever = p - o  # (N, 3)
        s = np.einsum("ni,ni->n", z, lever)
        c = o + z * s[:, None]
        # d c = do + dz s + z (dz . lever) + z z . (dp - do)
        Jc = (
            Jo
            + Jz * s[:, None, None]
            + z[:, :, None] * np.einsum("ni,nik->nk", lever, Jz)[:, None, :]
            + z[:, :, None] * np.einsum("ni,nik->nk", z, Jp[None] - Jo)[:, None, :]
        )
        wn = n_meas @ R.T
        wc = c_meas @ R.T
        wp = R @ p_home
        r = np.concatenate([(L * (z - wn)).ravel(), (c - (wc + t)).ravel(), p - (wp + t)])
        dir_pose = np.concatenate([L * _cross_matrix(wn), np.zeros((N, 3, 3))], axis=-1)
        J = np.concatenate(
            [
                np.concatenate([L * Jz[:, :, sel], dir_pose], axis=-1).reshape(-1, k + 6),
                np.concatenate([Jc[:, :, sel], _pose_columns(wc)], axis=-1).reshape(-1, k + 6),
                np.concatenate([Jp[:, sel], _pose_columns(wp[None])[0]], axis=-1),
            ]
        )
        return r, J

    # Start from the points: the nominal balls against the measured ones.
    T0 = kabsch(meas, chain(nominal, q).tcp_base)
    e, *_rest, ok, it = levenberg_marquardt(
        fun, k, T0[:3, :3], T0[:3, 3], physical_scale(mask), max_iterations=100
    )
    return Identified("cpa", _with_errors(nominal, sel, e), len(q), 6 * N + 3, ok, it)
