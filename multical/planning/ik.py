"""Inverse kinematics of spherical-wrist 6R robots like the Staubli TX90.

Closed form on the *ideal* structure of the table (alphas exactly 90 / 0 / 90 / -90 / 90 / 0
deg, betas zero, a4 = a5 = d5 = 0 so that axes 4-6 meet in the wrist centre), with every one
of the 8 branches; then Newton refinement on the full 6D pose with the real table, so a
calibrated model (beta != 0, small offsets everywhere) is solved exactly too.

Closed form (standard-DH reading of the Hayati rows, beta = 0):

- wrist centre ``o_5 = p_tcp - R_base_tcp (a6, 0, d6)`` (link 6 is ``Rz Tz(d6) Tx(a6)``);
- joint 1: the wrist centre seen from above is ``r (c1, s1) + off (s1, -c1)`` with the
  shoulder offset ``off = d2 + d3`` (TX90: -50 mm), so ``r = +-sqrt(rho^2 - off^2)``: the
  **shoulder** flag (``r > 0``: "righty", the wrist in front of axis 1's offset line);
- joints 2, 3: a planar 2R arm (``a2``, ``hypot(a3, d4)``) in the plane of frame 1:
  the **elbow** flag is the sign of the elbow angle ``beta = q3 + theta3 + atan2(-d4, a3)``;
- joints 4-6: ``R_3_6 = Rz(q4) Ry(q5) Rz(q6)`` (ZYZ Euler angles): the **wrist** flag is the
  sign of ``sin(q5 + theta5)``.

Branch index ``b = 4 * (shoulder < 0) + 2 * (elbow < 0) + (wrist < 0)``. Joints 4 and 6 are
returned in (-180, 180] deg; with +-270 deg ranges a controller may also reach them 360 deg
away (same pose, same flags).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from multical.kinematics.mdh import ALPHA, BETA, THETA, A, D, chain, fk_pose
from multical.kinematics.transforms import log_so3

Array = NDArray[np.float64]

N_BRANCHES = 8
BRANCH_FLAGS = tuple(
    (1 - 2 * ((b >> 2) & 1), 1 - 2 * ((b >> 1) & 1), 1 - 2 * (b & 1)) for b in range(8)
)
"""(shoulder, elbow, wrist) signs of each branch index, +1 or -1."""

_IDEAL_ALPHA_DEG = np.array([90.0, 0.0, 90.0, -90.0, 90.0, 0.0])
_STRUCTURE_TOL = np.deg2rad(5.0)
POSITION_TOL_MM = 1e-10
ROTATION_TOL_RAD = 1e-12


@dataclass(frozen=True)
class IKSolutions:
    """Every branch of every target.

    q_rad : (n, 8, 6) joint angles, rad (NaN where the branch does not exist);
    reachable : (n, 8) the closed form exists and the refinement converged;
    position_error_mm : (n, 8) |p_tcp(q) - p_target| after refinement, mm;
    rotation_error_rad : (n, 8) angle of ``R(q)^T R_target``, rad;
    within_limits : (n, 8) reachable and inside the joint limits given to :func:`solve_ik`
    (equal to ``reachable`` when none were given).
    Branch b has flags ``BRANCH_FLAGS[b]`` (shoulder, elbow, wrist).
    """

    q_rad: Array
    reachable: NDArray[np.bool_]
    position_error_mm: Array
    rotation_error_rad: Array
    within_limits: NDArray[np.bool_]


def check_structure(tcp_mdh: Array) -> None:
    """Raise ValueError unless the table has the TX90-like spherical-wrist structure."""
    m = np.asarray(tcp_mdh, dtype=float)
    if m.shape != (6, 5):
        raise ValueError(f"tcp_mdh has shape {m.shape}; the closed-form IK needs a 6R table (6, 5)")
    bad_alpha = np.abs(m[:, ALPHA] - np.deg2rad(_IDEAL_ALPHA_DEG)) > _STRUCTURE_TOL
    bad_beta = np.abs(m[:, BETA]) > _STRUCTURE_TOL
    offsets = np.abs(m[[3, 4, 4], [A, A, D]])
    if bad_alpha.any() or bad_beta.any() or np.any(offsets > 5.0):
        raise ValueError(
            "tcp_mdh: the closed-form IK needs a spherical wrist (a4 = a5 = d5 = 0) and alphas "
            "near (90, 0, 90, -90, 90, 0) deg like the Staubli TX90; this table differs"
        )


def _ideal(tcp_mdh: Array) -> Array:
    m = np.array(tcp_mdh, dtype=float, copy=True)
    m[:, ALPHA] = np.deg2rad(_IDEAL_ALPHA_DEG)
    m[:, BETA] = 0.0
    m[3, A] = m[4, A] = m[4, D] = 0.0
    return m


def _wrap(q: Array) -> Array:
    return np.pi - (np.pi - q) % (2 * np.pi)


def closed_form(tcp_mdh: Array, T_base_tcp: Array) -> tuple[Array, NDArray[np.bool_]]:
    """The 8 closed-form branches on the ideal structure of ``tcp_mdh``.

    tcp_mdh : (6, 5) TCP model (rod folded in); T_base_tcp : (n, 4, 4) target TCP frames in
    the base frame, mm. Returns q (n, 8, 6) rad and exists (n, 8).
    """
    m = _ideal(tcp_mdh)
    T = np.asarray(T_base_tcp, dtype=float).reshape(-1, 4, 4)
    n = T.shape[0]
    th, d, a = m[:, THETA], m[:, D], m[:, A]
    R = T[:, :3, :3]
    w = T[:, :3, 3] - R @ np.array([a[5], 0.0, d[5]])  # wrist centre, (n, 3)
    off = d[1] + d[2]
    L2, L3 = a[1], float(np.hypot(a[2], d[3]))
    psi3 = float(np.arctan2(-d[3], a[2]))
    rho2 = w[:, 0] ** 2 + w[:, 1] ** 2
    q = np.full((n, 8, 6), np.nan)
    ok = np.zeros((n, 8), dtype=bool)
    for s_idx, s in enumerate((1.0, -1.0)):
        r = s * np.sqrt(np.clip(rho2 - off**2, 0.0, None))
        ok_s = rho2 > off**2
        t1 = np.arctan2(w[:, 1], w[:, 0]) - np.arctan2(-off, r)
        x1, y1 = r - a[0], w[:, 2] - d[0]
        cb = (x1**2 + y1**2 - L2**2 - L3**2) / (2 * L2 * L3)
        ok_se = ok_s & (np.abs(cb) <= 1.0)
        for e_idx, e in enumerate((1.0, -1.0)):
            beta = e * np.arccos(np.clip(cb, -1.0, 1.0))
            u = np.arctan2(y1, x1) - np.arctan2(L3 * np.sin(beta), L2 + L3 * np.cos(beta))
            q123 = np.column_stack([t1 - th[0], u - th[1], beta - psi3 - th[2]])
            q0 = np.column_stack([q123, np.zeros((n, 3))])
            R03 = chain(m[:3], q123).frames[3][:, :, :3].transpose(1, 0, 2)  # (n, 3, 3)
            R36 = np.swapaxes(R03, 1, 2) @ R
            for w_idx, ws in enumerate((1.0, -1.0)):
                b = 4 * s_idx + 2 * e_idx + w_idx
                s5 = ws * np.hypot(R36[:, 0, 2], R36[:, 1, 2])
                q5 = np.arctan2(s5, R36[:, 2, 2])
                q4 = np.arctan2(ws * R36[:, 1, 2], ws * R36[:, 0, 2])
                q6 = np.arctan2(ws * R36[:, 2, 1], -ws * R36[:, 2, 0])
                q0[:, 3], q0[:, 4], q0[:, 5] = q4 - th[3], q5 - th[4], q6 - th[5]
                q[:, b] = q0
                ok[:, b] = ok_se
    q[..., 3:] = _wrap(q[..., 3:])
    q[..., 0] = _wrap(q[..., 0])
    return q, ok


def pose_jacobian(tcp_mdh: Array, q_rad: Array) -> tuple[Array, Array]:
    """TCP frame and geometric Jacobian.

    tcp_mdh : (N, 5); q_rad : (n, N). Returns ``T_base_tcp`` (n, 4, 4) and J (n, 6, N):
    rows 0-2 TCP velocity (mm/rad), rows 3-5 angular velocity (rad/rad), base frame.
    """
    ch = chain(tcp_mdh, q_rad)
    fr = ch.frames  # (N+1, 3, n, 4)
    N, n = fr.shape[0] - 1, fr.shape[2]
    z = np.transpose(fr[:N, :, :, 2], (2, 1, 0))  # (n, 3, N) joint axes
    o = np.transpose(fr[:N, :, :, 3], (2, 1, 0))  # (n, 3, N) points on them
    p = fr[N, :, :, 3].T  # (n, 3)
    J = np.empty((n, 6, N))
    J[:, :3] = np.cross(z, p[:, :, None] - o, axis=1)
    J[:, 3:] = z
    T = np.zeros((n, 4, 4))
    T[:, :3, :] = np.transpose(fr[N], (1, 0, 2))
    T[:, 3, 3] = 1.0
    return T, J


def _rotation_error(R_target: Array, R: Array) -> Array:
    """(n, 3) rotation vector taking R to R_target (base frame), rad."""
    # log_so3 evaluates its wide-angle branch for the whole batch once any angle exceeds
    # pi / 2 and divides 0 / 0 for the near-identity entries it then discards: silence that.
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(log_so3(R_target @ np.swapaxes(R, 1, 2)))


def refine(
    tcp_mdh: Array, T_base_tcp: Array, q_start_rad: Array, iterations: int = 20
) -> tuple[Array, Array, Array]:
    """Newton on the 6D pose error with the full table, from given starts.

    tcp_mdh : (N, 5); T_base_tcp : (n, 4, 4) targets; q_start_rad : (n, N).
    Returns q (n, N) rad, position error (n,) mm, rotation error (n,) rad. Converges
    quadratically from the closed form of a nearby ideal table (calibration errors are
    ~1e-3 of the link lengths): 2-4 iterations to round-off.
    """
    q = np.array(q_start_rad, dtype=float, copy=True)
    T_t = np.asarray(T_base_tcp, dtype=float)
    dp = dr = np.zeros(len(q))
    for _ in range(iterations):
        T, J = pose_jacobian(tcp_mdh, q)
        err_p = T_t[:, :3, 3] - T[:, :3, 3]
        err_r = _rotation_error(T_t[:, :3, :3], T[:, :3, :3])
        dp, dr = np.linalg.norm(err_p, axis=1), np.linalg.norm(err_r, axis=1)
        active = (dp > POSITION_TOL_MM) | (dr > ROTATION_TOL_RAD)
        if not active.any():
            break
        rhs = np.concatenate([err_p, err_r], axis=1)[active]
        try:
            step = np.linalg.solve(J[active], rhs[..., None])[..., 0]
        except np.linalg.LinAlgError:
            step = (np.linalg.pinv(J[active]) @ rhs[..., None])[..., 0]
        q[active] += step
    T = fk_pose(tcp_mdh, q)
    dp = np.linalg.norm(T_t[:, :3, 3] - T[:, :3, 3], axis=1)
    dr = np.linalg.norm(_rotation_error(T_t[:, :3, :3], T[:, :3, :3]), axis=1)
    return q, dp, dr


def solve_ik(
    tcp_mdh: Array,
    T_base_tcp: Array,
    tol_mm: float = 1e-9,
    joint_limits_rad: Array | None = None,
) -> IKSolutions:
    """Every IK branch of every target frame, exact for the given (possibly calibrated) table.

    tcp_mdh : (6, 5) TCP model in mm / rad (rod folded in, see ``Rod.tcp_mdh``);
    T_base_tcp : (n, 4, 4) target TCP frames in the base frame, mm.
    joint_limits_rad : (6, 2) lower / upper limits, rad (``Robot.joint_limits_rad``).
    A branch is reachable when the closed form exists and the refined pose matches to
    ``tol_mm`` (and 1e-9 rad); ``within_limits`` also requires the joint limits.
    """
    check_structure(tcp_mdh)
    T = np.asarray(T_base_tcp, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T_base_tcp has shape {T.shape}; expected (n, 4, 4)")
    q0, exists = closed_form(tcp_mdh, T)
    n = T.shape[0]
    flat_q = q0.reshape(-1, 6)
    flat_ok = exists.ravel()
    T_rep = np.repeat(T, 8, axis=0)
    q = np.full_like(flat_q, np.nan)
    dp = np.full(len(flat_q), np.inf)
    dr = np.full(len(flat_q), np.inf)
    if flat_ok.any():
        qr, dpr, drr = refine(tcp_mdh, T_rep[flat_ok], flat_q[flat_ok])
        q[flat_ok], dp[flat_ok], dr[flat_ok] = qr, dpr, drr
    q[:, 0] = _wrap(q[:, 0])
    q[:, 3:] = _wrap(q[:, 3:])
    reach = flat_ok & (dp <= tol_mm) & (dr <= 1e-9)
    inside = reach.copy()
    if joint_limits_rad is not None:
        lim = np.asarray(joint_limits_rad, dtype=float)
        if lim.shape != (6, 2):
            raise ValueError(f"joint_limits_rad has shape {lim.shape}; expected (6, 2), rad")
        with np.errstate(invalid="ignore"):
            inside &= np.all((q >= lim[:, 0]) & (q <= lim[:, 1]), axis=1)
    return IKSolutions(
        q.reshape(n, 8, 6),
        reach.reshape(n, 8),
        dp.reshape(n, 8),
        dr.reshape(n, 8),
        inside.reshape(n, 8),
    )


def branch_flags(tcp_mdh: Array, q_rad: Array) -> NDArray[np.int64]:
    """(n, 3) shoulder, elbow, wrist signs (+1 / -1) of configurations q_rad (n, 6), rad.

    Computed from the ideal structure as in the module doc, so they name the closed-form
    branch a configuration belongs to (what a controller's config flags select).
    """
    m = _ideal(tcp_mdh)
    q = np.atleast_2d(np.asarray(q_rad, dtype=float))
    fr = chain(m, q).frames
    w = fr[4, :, :, 3].T  # wrist centre (origin of frame 4)
    c1, s1 = np.cos(q[:, 0] + m[0, THETA]), np.sin(q[:, 0] + m[0, THETA])
    r = w[:, 0] * c1 + w[:, 1] * s1
    beta = q[:, 2] + m[2, THETA] + np.arctan2(-m[3, D], m[2, A])
    flags = np.column_stack(
        [np.sign(r), np.sign(np.sin(beta)), np.sign(np.sin(q[:, 4] + m[4, THETA]))]
    )
    flags = np.nan_to_num(flags, nan=1.0)
    flags[flags == 0] = 1  # exactly singular (or NaN): call it positive
    return flags.astype(np.int64)


def branch_index(flags: NDArray[np.int64]) -> NDArray[np.int64]:
    """(n,) branch index 0..7 from (n, 3) flags (see module doc)."""
    f = np.asarray(flags)
    return np.asarray(4 * (f[:, 0] < 0) + 2 * (f[:, 1] < 0) + (f[:, 2] < 0), dtype=np.int64)
