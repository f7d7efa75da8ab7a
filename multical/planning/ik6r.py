"""Inverse kinematics of any 6R arm from its MDH table: a closed form where the structure has
one, a general solver for the rest, every branch with its configuration flags.

Structure is read from the joint axes at q = 0 (product of exponentials:
``T(q) = exp(q_1 [u_1]) ... exp(q_6 [u_6]) T(0)``, axes through points ``p_i`` with signed
directions ``u_i``), never from a robot's numbers:

- **arm**: axis 1 at right angles to axis 2, axes 2 and 3 parallel (within
  ``STRUCTURE_DEG``). Every preset has it (TX90, KUKA, ABB, FANUC, Yaskawa, UR);
- **spherical wrist**: axes 4, 5, 6 meet in one point (within ``WRIST_MM``): the TX90, KR 16,
  IRB 2600, M-20iA, GP25. Not the UR (axes 2, 3, 4 parallel, wrist offsets).

Closed form (arm + spherical wrist; both shoulder-offset families, as the geometry carries
them): the wrist centre ``c = p - R v`` (v: the TCP seen from the wrist centre in the TCP
frame); joint 1 keeps c's offset ``h`` along axis 2 from axis 1 (lateral offset: TX90's
-50 mm; 0 for KUKA-like arms, whose offset is radial, ``a1``):
``A cos q1 + B sin q1 = h`` -> two **shoulder** solutions; joints 2, 3: a planar 2R problem in
the plane normal to axis 2 (radial offset and elbow offset are just where the axes' points
are) -> two **elbow** solutions; joints 4-6: Paden-Kahan subproblem 2 then 1 on
``Rot(u4,q4) Rot(u5,q5) Rot(u6,q6) = M`` -> two **wrist** solutions. Then Newton on the full
6D pose with the real table (:func:`multical.planning.ik.refine`), so calibrated tables with
small betas and offsets are solved exactly too.

General solver (any 6R): damped least squares on the 6D pose from ``seeds`` joint vectors per
target, polished by Newton; converged solutions are clustered (joint vectors equal modulo
2 pi within ``CLUSTER_RAD``) into branches.

Configuration flags (shoulder, elbow, wrist), +1 / -1, for arms with the arm structure,
computed from a configuration alone (so closed-form and general solutions are compared by
them): **shoulder** the sign of ``q1 - phi`` in the joint-1 equation above, for the point
``P`` where axes 5 and 6 meet (the wrist centre; a UR's frame-5 origin); **elbow** the sign of
the elbow angle from (axis 2 -> axis 3) to (axis 3 -> the next point: axis 4 where it is
parallel to axis 2, as on a UR, else ``P``) in the plane normal to axis 2; **wrist** the sign of
``(z4 x z6) . z5`` (the side of the q5 singularity). Branch index
``4 (shoulder < 0) + 2 (elbow < 0) + (wrist < 0)``, as in :mod:`multical.planning.ik`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from multical.identify.parameters import ANGLE_SCALE_MM
from multical.kinematics.mdh import fk_pose
from multical.planning.ik import (
    N_BRANCHES,
    IKSolutions,
    _rotation_error,
    check_structure,
    pose_jacobian,
    refine,
    solve_ik,
)
from multical.robots.axes import axes_from_mdh

Array = NDArray[np.float64]

STRUCTURE_DEG = 5.0
WRIST_MM = 5.0
CLUSTER_RAD = 1e-6
TOL_MM = 1e-9
TOL_RAD = 1e-9


@dataclass(frozen=True)
class Structure:
    """Zero-pose geometry of a 6R table in frame 0.

    points_mm, directions : (6, 3) joint axes; T0_tcp : (4, 4) TCP at q = 0, mm;
    arm : axis 1 at right angles to axis 2 and axes 2, 3 parallel; spherical : axes 4-6 meet;
    wrist_point_mm : (3,) where axes 5 and 6 meet (nearest point); axis4_parallel : axis 4
    parallel to axis 2 (UR-like).
    """

    points_mm: Array
    directions: Array
    T0_tcp: Array
    arm: bool
    spherical: bool
    wrist_point_mm: Array
    axis4_parallel: bool


def _nearest_point(points: Array, dirs: Array) -> tuple[Array, float]:
    """Least-squares point nearest to lines (k, 3), and its largest distance to them, mm."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for p, u in zip(points, dirs, strict=True):
        P = np.eye(3) - np.outer(u, u)
        A += P
        b += P @ p
    c = np.asarray(np.linalg.lstsq(A, b, rcond=None)[0], dtype=float)
    dist = [
        np.linalg.norm((np.eye(3) - np.outer(u, u)) @ (c - p))
        for p, u in zip(points, dirs, strict=True)
    ]
    return c, float(max(dist))


def structure(tcp_mdh: Array) -> Structure:
    m = np.asarray(tcp_mdh, dtype=float)
    if m.shape != (6, 5):
        raise ValueError(f"tcp_mdh has shape {m.shape}; the 6R IK needs a (6, 5) table")
    ax = axes_from_mdh(m)
    p, u = ax.points_mm, ax.directions
    tol = np.sin(np.deg2rad(STRUCTURE_DEG))
    arm = abs(u[0] @ u[1]) < tol and np.linalg.norm(np.cross(u[1], u[2])) < tol
    wc, spread = _nearest_point(p[3:], u[3:])
    w56, _ = _nearest_point(p[4:], u[4:])
    axis4_par = np.linalg.norm(np.cross(u[1], u[3])) < tol
    return Structure(
        p,
        u,
        ax.T_base_flange,
        bool(arm),
        bool(arm and spread < WRIST_MM),
        wc if spread < WRIST_MM else w56,
        bool(axis4_par),
    )


def _rot(u: Array, q: Array) -> Array:
    """(n, 3, 3) rotations by q (n,) about the unit axis u (3,) (Rodrigues)."""
    K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    s, c = np.sin(q)[:, None, None], np.cos(q)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def _sp1(w: Array, p: Array, q: Array) -> Array:
    """Paden-Kahan 1: angle (n,) turning p (n, 3) to q (n, 3) about the unit axis w (3,)."""
    pp = p - np.outer(p @ w, w)
    qq = q - np.outer(q @ w, w)
    return np.arctan2(np.cross(pp, qq) @ w, np.einsum("ij,ij->i", pp, qq))


def _wrap(q: Array) -> Array:
    return np.pi - (np.pi - q) % (2 * np.pi)


def _planar(u2: Array) -> tuple[Array, Array]:
    e1 = np.cross(u2, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 0.5:
        e1 = np.cross(u2, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(u2, e1)


def _angle2(v: Array) -> Array:
    return np.arctan2(v[..., 1], v[..., 0])


def closed_form(st: Structure, T_base_tcp: Array) -> tuple[Array, NDArray[np.bool_]]:
    """The 8 closed-form candidates (n, 8, 6) rad and where they exist (n, 8), on the ideal
    structure (module doc); refine them on the real table."""
    T = np.asarray(T_base_tcp, dtype=float).reshape(-1, 4, 4)
    n = len(T)
    p, u = st.points_mm, st.directions
    u1, u2 = u[0], u[1]
    s3 = float(np.sign(u[2] @ u2))
    c0 = st.wrist_point_mm
    R0 = st.T0_tcp[:3, :3]
    v_tcp = R0.T @ (st.T0_tcp[:3, 3] - c0)  # wrist centre -> TCP in the TCP frame
    R = T[:, :3, :3]
    c = T[:, :3, 3] - R @ v_tcp
    h = (c0 - p[0]) @ u2
    A = (c - p[0]) @ u2
    B = (c - p[0]) @ np.cross(u1, u2)
    rho = np.hypot(A, B)
    e1, e2 = _planar(u2)
    to2 = np.stack([e1, e2])  # (2, 3)
    P2, P3, C0 = to2 @ p[1], to2 @ p[2], to2 @ c0
    L2, L3 = np.linalg.norm(P3 - P2), np.linalg.norm(C0 - P3)
    psi0 = float(_angle2(C0 - P3) - _angle2(P3 - P2))
    q = np.full((n, 8, 6), np.nan)
    ok = np.zeros((n, 8), dtype=bool)
    for si, sh in enumerate((1.0, -1.0)):
        ok1 = rho >= abs(h)
        q1 = np.arctan2(B, A) + sh * np.arccos(np.clip(h / np.where(rho > 0, rho, 1), -1, 1))
        c1 = np.einsum("nij,nj->ni", np.swapaxes(_rot(u1, q1), 1, 2), c - p[0]) + p[0]
        C1 = c1 @ to2.T
        D2 = np.sum((C1 - P2) ** 2, axis=1)
        cpsi = (D2 - L2**2 - L3**2) / (2 * L2 * L3)
        ok2 = ok1 & (np.abs(cpsi) <= 1.0)
        for ei, el in enumerate((1.0, -1.0)):
            psi = el * np.arccos(np.clip(cpsi, -1, 1))
            q3 = s3 * (psi - psi0)
            ang = _angle2(C0 - P3)[None] + s3 * q3
            C = P3 + L3 * np.column_stack([np.cos(ang), np.sin(ang)])
            q2 = _angle2(C1 - P2) - _angle2(C - P2)
            R123 = _rot(u1, q1) @ _rot(u2, q2) @ _rot(u[2], q3)
            M = np.swapaxes(R123, 1, 2) @ R @ R0.T
            w4, w5, w6 = u[3], u[4], u[5]
            target = M @ w6
            b45 = w4 @ w5
            den = b45**2 - 1.0
            alpha = (b45 * (w5 @ w6) - target @ w4) / den
            beta = (b45 * (target @ w4) - w5 @ w6) / den
            cr = np.cross(w4, w5)
            g2 = (1.0 - alpha**2 - beta**2 - 2 * alpha * beta * b45) / (cr @ cr)
            for wi, ws in enumerate((1.0, -1.0)):
                z = (
                    np.outer(alpha, w4)
                    + np.outer(beta, w5)
                    + np.outer(ws * np.sqrt(np.clip(g2, 0, None)), cr)
                )
                q5 = _sp1(w5, np.broadcast_to(w6, z.shape), z)
                q4 = _sp1(w4, z, target)
                N = np.swapaxes(_rot(w4, q4) @ _rot(w5, q5), 1, 2) @ M
                x = np.cross(w6, e1 if abs(w6 @ e1) < 0.9 else e2)
                x /= np.linalg.norm(x)
                q6 = _sp1(w6, np.broadcast_to(x, (n, 3)), N @ x)
                b = 4 * si + 2 * ei + wi
                q[:, b] = _wrap(np.column_stack([q1, q2, q3, q4, q5, q6]))
                ok[:, b] = ok2 & (g2 >= -1e-9)
    return q, ok


def configuration_flags(st: Structure, q_rad: Array) -> NDArray[np.int64]:
    """(n, 3) shoulder, elbow, wrist flags (module doc) of joints q_rad (n, 6); zeros where the
    arm structure is absent."""
    q = np.atleast_2d(np.asarray(q_rad, dtype=float))
    n = len(q)
    if not st.arm:
        return np.zeros((n, 3), dtype=np.int64)
    p, u = st.points_mm, st.directions
    u1, u2 = u[0], u[1]
    # positions after joints 2.. (frame of joint 1 undone): rotate the zero-pose points
    R2 = _rot(u2, q[:, 1])
    R3 = R2 @ _rot(u[2], q[:, 2])
    R4 = R3 @ _rot(u[3], q[:, 3])
    R5 = R4 @ _rot(u[4], q[:, 4])
    P3 = p[1] + np.einsum("nij,j->ni", R2, p[2] - p[1])
    P4 = P3 + np.einsum("nij,j->ni", R3, p[3] - p[2])
    # joint 4 moves the wrist point unless it lies on axis 4 (spherical wrist); joint 5 never
    Pw = P4 + np.einsum("nij,j->ni", R4, st.wrist_point_mm - p[3])
    # shoulder: with joint 1 applied, phi of the wrist point; sign of q1 - phi
    R1 = _rot(u1, q[:, 0])
    c = np.einsum("nij,nj->ni", R1, Pw - p[0])
    A, B = c @ u2, c @ np.cross(u1, u2)
    shoulder = np.sign(np.sin(q[:, 0] - np.arctan2(B, A)))
    e1, e2 = _planar(u2)
    to2 = np.stack([e1, e2])
    nxt = P4 if st.axis4_parallel else Pw
    v1 = (P3 - p[1]) @ to2.T
    v2 = (nxt - P3) @ to2.T
    elbow = np.sign(v1[:, 0] * v2[:, 1] - v1[:, 1] * v2[:, 0])
    z4 = np.einsum("nij,j->ni", R3, u[3])
    z5 = np.einsum("nij,j->ni", R4, u[4])
    z6 = np.einsum("nij,j->ni", R5, u[5])
    wrist = np.sign(np.einsum("ni,ni->n", np.cross(z4, z6), z5))
    flags = np.column_stack([shoulder, elbow, wrist])
    flags[flags == 0] = 1
    return flags.astype(np.int64)


def branch_of(flags: NDArray[np.int64]) -> NDArray[np.int64]:
    f = np.asarray(flags)
    return np.asarray(4 * (f[:, 0] < 0) + 2 * (f[:, 1] < 0) + (f[:, 2] < 0), dtype=np.int64)


def _dls(tcp_mdh: Array, T_t: Array, q: Array, iterations: int, damping: float) -> Array:
    """Damped least squares on the scaled 6D pose error, vectorised over starts."""
    scale = np.array([1, 1, 1, ANGLE_SCALE_MM, ANGLE_SCALE_MM, ANGLE_SCALE_MM])
    for _ in range(iterations):
        T, J = pose_jacobian(tcp_mdh, q)
        err = (
            np.concatenate(
                [T_t[:, :3, 3] - T[:, :3, 3], _rotation_error(T_t[:, :3, :3], T[:, :3, :3])], axis=1
            )
            * scale
        )
        Js = J * scale[None, :, None]
        JJt = Js @ np.swapaxes(Js, 1, 2) + damping**2 * np.eye(6)
        step = np.swapaxes(Js, 1, 2) @ np.linalg.solve(JJt, err[..., None])
        q = q + np.clip(step[..., 0], -0.5, 0.5)
    return q


@dataclass(frozen=True)
class Branches:
    """Every solution found per target.

    q_rad : (n, K, 6) joints in (-pi, pi], NaN-padded; count : (n,) solutions per target;
    flags : (n, K, 3) configuration flags; branch : (n, K) branch index (-1 padding);
    position_error_mm, rotation_error_rad : (n, K) after polishing.
    """

    q_rad: Array
    count: NDArray[np.int64]
    flags: NDArray[np.int64]
    branch: NDArray[np.int64]
    position_error_mm: Array
    rotation_error_rad: Array


def _pack(
    st: Structure, sols: list[list[Array]], errs: list[list[tuple[float, float]]]
) -> Branches:
    n = len(sols)
    K = max([len(s) for s in sols] + [1])
    q = np.full((n, K, 6), np.nan)
    pe = np.full((n, K), np.nan)
    re = np.full((n, K), np.nan)
    for i, (s, e) in enumerate(zip(sols, errs, strict=True)):
        if s:
            q[i, : len(s)] = np.array(s)
            pe[i, : len(s)] = [x[0] for x in e]
            re[i, : len(s)] = [x[1] for x in e]
    count = np.array([len(s) for s in sols], dtype=np.int64)
    flat = q.reshape(-1, 6)
    valid = ~np.isnan(flat[:, 0])
    flags = np.zeros((n * K, 3), dtype=np.int64)
    if valid.any():
        flags[valid] = configuration_flags(st, flat[valid])
    branch = np.full(n * K, -1, dtype=np.int64)
    branch[valid] = branch_of(flags[valid]) if st.arm else -1
    return Branches(q, count, flags.reshape(n, K, 3), branch.reshape(n, K), pe, re)


def _cluster(
    q: Array, ok: NDArray[np.bool_], dp: Array, dr: Array
) -> tuple[list[Array], list[tuple[float, float]]]:
    out: list[Array] = []
    errs: list[tuple[float, float]] = []
    for qi, oki, dpi, dri in zip(q, ok, dp, dr, strict=True):
        if not oki:
            continue
        w = _wrap(qi)
        if any(np.abs(_wrap(w - o)).max() < CLUSTER_RAD for o in out):
            continue
        out.append(w)
        errs.append((float(dpi), float(dri)))
    return out, errs


def _polish(tcp_mdh: Array, T_t: Array, q: Array) -> tuple[Array, NDArray[np.bool_], Array, Array]:
    qr, dp, dr = refine(tcp_mdh, T_t, q, iterations=30)
    return qr, (dp <= TOL_MM) & (dr <= TOL_RAD), dp, dr


def solve_closed_form(tcp_mdh: Array, T_base_tcp: Array) -> Branches:
    """Every closed-form branch, refined on the real table; needs a spherical wrist."""
    st = structure(tcp_mdh)
    if not st.spherical:
        raise ValueError(
            "tcp_mdh: no closed form: the closed form needs axis 1 at right angles to axis 2, "
            "axes 2 and 3 parallel and axes 4-6 meeting; use solve_general"
        )
    T = np.asarray(T_base_tcp, dtype=float).reshape(-1, 4, 4)
    q0, exists = closed_form(st, T)
    n = len(T)
    flat, flat_ok = q0.reshape(-1, 6), exists.ravel()
    qr = np.full_like(flat, np.nan)
    good = np.zeros(len(flat), dtype=bool)
    dp = np.full(len(flat), np.inf)
    dr = np.full(len(flat), np.inf)
    if flat_ok.any():
        qr[flat_ok], good[flat_ok], dp[flat_ok], dr[flat_ok] = _polish(
            tcp_mdh, np.repeat(T, 8, axis=0)[flat_ok], flat[flat_ok]
        )
    sols, errs = [], []
    for i in range(n):
        s = slice(8 * i, 8 * i + 8)
        a, b = _cluster(qr[s], good[s], dp[s], dr[s])
        sols.append(a)
        errs.append(b)
    return _pack(st, sols, errs)


def solve_general(
    tcp_mdh: Array, T_base_tcp: Array, seeds: int = 96, rng_seed: int = 0
) -> Branches:
    """Every branch found from ``seeds`` starts per target (module doc), any 6R table."""
    st = structure(tcp_mdh)
    T = np.asarray(T_base_tcp, dtype=float).reshape(-1, 4, 4)
    n = len(T)
    starts = np.random.default_rng(rng_seed).uniform(-np.pi, np.pi, (seeds, 6))
    q0 = np.tile(starts, (n, 1))
    T_rep = np.repeat(T, seeds, axis=0)
    q = _dls(tcp_mdh, T_rep, q0, iterations=40, damping=5.0)
    q, good, dp, dr = _polish(tcp_mdh, T_rep, q)
    sols, errs = [], []
    for i in range(n):
        s = slice(seeds * i, seeds * (i + 1))
        a, b = _cluster(q[s], good[s], dp[s], dr[s])
        sols.append(a)
        errs.append(b)
    return _pack(st, sols, errs)


def solve(tcp_mdh: Array, T_base_tcp: Array) -> Branches:
    """The closed form where the structure has one, else the general solver."""
    if structure(tcp_mdh).spherical:
        return solve_closed_form(tcp_mdh, T_base_tcp)
    return solve_general(tcp_mdh, T_base_tcp)


def fk_check(tcp_mdh: Array, T_base_tcp: Array, b: Branches) -> tuple[float, float]:
    """Largest position (mm) and rotation (rad) error of every solution's FK to its target."""
    T = np.asarray(T_base_tcp, dtype=float).reshape(-1, 4, 4)
    K = b.q_rad.shape[1]
    flat = b.q_rad.reshape(-1, 6)
    valid = ~np.isnan(flat[:, 0])
    if not valid.any():
        return 0.0, 0.0
    Tq = fk_pose(tcp_mdh, flat[valid])
    Tt = np.repeat(T, K, axis=0)[valid]
    dp = np.linalg.norm(Tq[:, :3, 3] - Tt[:, :3, 3], axis=1)
    dr = np.linalg.norm(_rotation_error(Tt[:, :3, :3], Tq[:, :3, :3]), axis=1)
    return float(dp.max()), float(dr.max())


def solve_slots(
    tcp_mdh: Array, T_base_tcp: Array, joint_limits_rad: Array | None = None, seeds: int = 32
) -> IKSolutions:
    """Every branch in the 8 slots of :class:`multical.planning.ik.IKSolutions` (slot = branch
    index), for any 6R with the arm structure: the TX90-structure closed form of
    :mod:`multical.planning.ik` where it applies (so TX90 pools are unchanged), else the
    closed form above or the general solver (``seeds`` starts per target)."""
    try:
        check_structure(tcp_mdh)
    except ValueError:
        pass
    else:
        return solve_ik(tcp_mdh, T_base_tcp, joint_limits_rad=joint_limits_rad)
    st = structure(tcp_mdh)
    if not st.arm:
        raise ValueError(
            "tcp_mdh: planning needs axis 1 at right angles to axis 2 and axes 2, 3 parallel "
            "(every industrial 6R preset has them) to name its branches"
        )
    T = np.asarray(T_base_tcp, dtype=float).reshape(-1, 4, 4)
    b = solve_closed_form(tcp_mdh, T) if st.spherical else solve_general(tcp_mdh, T, seeds)
    n = len(T)
    q = np.full((n, N_BRANCHES, 6), np.nan)
    dp = np.full((n, N_BRANCHES), np.inf)
    dr = np.full((n, N_BRANCHES), np.inf)
    rows, cols = np.nonzero(b.branch >= 0)
    slot = b.branch[rows, cols]
    q[rows, slot] = b.q_rad[rows, cols]
    dp[rows, slot] = b.position_error_mm[rows, cols]
    dr[rows, slot] = b.rotation_error_rad[rows, cols]
    reach = ~np.isnan(q[..., 0])
    inside = reach.copy()
    if joint_limits_rad is not None:
        lim = np.asarray(joint_limits_rad, dtype=float)
        with np.errstate(invalid="ignore"):
            inside &= np.all((q >= lim[:, 0]) & (q <= lim[:, 1]), axis=2)
    return IKSolutions(q, reach, dp, dr, inside)


def upright_home_rad(tcp_mdh: Array) -> Array:
    """(6,) the "arm upright" pose of an arm-structured 6R: joints 2 and 3 turned so the upper
    arm (axis 2 -> axis 3) and the forearm (axis 3 -> wrist point) point along the base z
    axis, the other joints at 0 (the TX90's zero pose is this pose: all zeros)."""
    st = structure(tcp_mdh)
    q = np.zeros(6)
    if not st.arm:
        return q
    p, u = st.points_mm, st.directions
    e1, e2 = _planar(u[1])
    to2 = np.stack([e1, e2])
    up = float(_angle2(to2 @ np.array([0.0, 0.0, 1.0])))
    P2, P3, C0 = to2 @ p[1], to2 @ p[2], to2 @ st.wrist_point_mm
    q[1] = _wrap(np.array(up - _angle2(P3 - P2)))
    s3 = float(np.sign(u[2] @ u[1]))
    # after q2 the forearm's angle is angle(C0 - P3) + q2; turn it to 'up' with joint 3
    q[2] = _wrap(np.array(s3 * (up - (_angle2(C0 - P3) + q[1]))))
    return q
