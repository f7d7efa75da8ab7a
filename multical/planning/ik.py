"""Inverse kinematics of any 6R arm from its MDH table: a closed form where the structure has
one, a general solver for the rest, every branch with its configuration flags.

Structure is read from the joint axes at q = 0 (product of exponentials:
``T(q) = exp(q_1 [u_1]) ... exp(q_6 [u_6]) T(0)``, axes through points ``p_i`` with signed
directions ``u_i``), never from a robot's numbers:

- **arm**: axis 1 at right angles to axis 2, axes 2 and 3 parallel (within
  ``STRUCTURE_DEG``). Every preset has it (TX90, KUKA, ABB, FANUC, Yaskawa, UR);
- **spherical wrist**: axes 4, 5, 6 meet in one point (within ``WRIST_MM``): the TX90, KR 16,
  IRB 2600, M-20iA, GP25;
- **parallel wrist** (the UR family): axes 2, 3, 4 parallel, axis 5 at right angles to them,
  axes 5 and 6 meeting (within ``WRIST_MM``), whatever the offsets along and across them.

Spherical closed form (both shoulder-offset families, as the geometry carries them): the wrist
centre ``c = p - R v`` (v: the TCP seen from the wrist centre in the TCP frame); joint 1 keeps
c's offset ``h`` along axis 2 from axis 1 (lateral offset: TX90's -50 mm; 0 for KUKA-like arms,
whose offset is radial, ``a1``): ``A cos q1 + B sin q1 = h`` -> two **shoulder** solutions;
joints 2, 3: a planar 2R problem in the plane normal to axis 2 (radial offset and elbow offset
are just where the axes' points are) -> two **elbow** solutions; joints 4-6: Paden-Kahan
subproblem 2 then 1 on ``Rot(u4,q4) Rot(u5,q5) Rot(u6,q6) = M`` -> two **wrist** solutions.

Parallel-wrist closed form (derived on the axes, in the spirit of Hawkins' UR-5/UR-10
analysis, so any offsets of the MDH table are where the axes' points are): the point ``W``
where axes 5 and 6 meet is fixed to the TCP, so known from the target. Axis 5 is at right
angles to the three parallel axes, so every point of it keeps one offset ``h`` along them:
``A cos q1 + B sin q1 = h`` for W -> two **shoulder** solutions. Rotations about axes 2-4
leave their common direction ``u2`` alone, so ``u2 . Rot(u5, q5) u6 = u2' . z6`` (z6: axis 6
at the target, u2' axis 2 after joint 1) -> two **wrist** solutions; then
``Rot(u6, q6) M^T u2 = Rot(u5, q5)^T u2`` (subproblem 1, M: the target's rotation after joint
1) gives q6, and the remaining rotation about u2 the sum ``q2 + q3 + q4``. The point on axis 4
is ``W`` minus the turned zero-pose vector from axis 4 to W: a planar 2R problem in joints 2
and 3 -> two **elbow** solutions; q4 from the sum.

Each closed-form candidate is refined by Newton on the full 6D pose with the real table
(:func:`refine`), so calibrated tables with small betas and offsets are solved exactly too; a
candidate counts when its FK matches the target to ``TOL_MM`` and ``TOL_RAD``.

General solver (any 6R, used only where no closed form applies): damped least squares on the
6D pose from ``seeds`` joint vectors per target, polished by Newton; converged solutions are
clustered (joint vectors equal modulo 2 pi within ``CLUSTER_RAD``) into branches.

Configuration flags (shoulder, elbow, wrist), +1 / -1, for arms with the arm structure,
computed from a configuration alone (so closed-form and general solutions are compared by
them; what a controller's configuration flags select): **shoulder** the sign of the wrist
point ``P`` (where axes 5 and 6 meet) along the arm's heading, the direction the arm points
from axis 1 at q = 0 turned by joint 1 (Staubli's righty / lefty, KUKA's basic / overhead
area); **elbow** the sign of the elbow angle from (axis 2 -> axis 3) to (axis 3 -> the next
point: axis 4 where it is parallel to axis 2, as on a UR, else ``P``) in the plane normal to
axis 2; **wrist** the sign of ``(z4 x z6) . z5`` (the side of the q5 singularity). Branch
index ``b = 4 (shoulder < 0) + 2 (elbow < 0) + (wrist < 0)``, the slot of
:class:`IKSolutions`.

Joints come back in (-180, 180] deg. A joint whose range spans more than a turn also reaches
the pose 360 deg away (same flags): :func:`nearest_turn` and :func:`turn_variants` give those
copies inside the limits; :func:`solve_ik` puts a copy inside the limits in the slot when the
(-180, 180] one is outside.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from multical.identify.parameters import ANGLE_SCALE_MM
from multical.kinematics.mdh import chain, fk_pose
from multical.kinematics.transforms import log_so3
from multical.robots.axes import axes_from_mdh

Array = NDArray[np.float64]

N_BRANCHES = 8
BRANCH_FLAGS = tuple(
    (1 - 2 * ((b >> 2) & 1), 1 - 2 * ((b >> 1) & 1), 1 - 2 * (b & 1)) for b in range(8)
)
"""(shoulder, elbow, wrist) signs of each branch index, +1 or -1."""

STRUCTURE_DEG = 5.0
WRIST_MM = 5.0
CLUSTER_RAD = 1e-6
TOL_MM = 1e-9
TOL_RAD = 1e-9
REACH_SLACK = 2e-2
"""A closed-form candidate is tried (and kept if refinement converges) up to this relative
distance beyond the ideal structure's reach: a calibrated table reaches slightly farther or
less far than the ideal one at a stretched arm, at the shoulder and at the wrist."""
POSITION_TOL_MM = 1e-10
ROTATION_TOL_RAD = 1e-12
"""Newton stops below these (:func:`refine`)."""


@dataclass(frozen=True)
class Structure:
    """Zero-pose geometry of a 6R table in frame 0.

    points_mm, directions : (6, 3) joint axes; T0_tcp : (4, 4) TCP at q = 0, mm;
    arm : axis 1 at right angles to axis 2 and axes 2, 3 parallel; spherical : axes 4-6 meet;
    parallel_wrist : axes 2-4 parallel, axis 5 at right angles to them, axes 5 and 6 meet;
    wrist_point_mm : (3,) where axes 4-6 (spherical) or 5 and 6 meet (nearest point);
    axis4_parallel : axis 4 parallel to axis 2; heading : (3,) unit direction the arm points
    from axis 1 at q = 0 (normal to axes 1 and 2).
    """

    points_mm: Array
    directions: Array
    T0_tcp: Array
    arm: bool
    spherical: bool
    parallel_wrist: bool
    wrist_point_mm: Array
    axis4_parallel: bool
    heading: Array

    @property
    def closed_form(self) -> str | None:
        """ "spherical", "parallel" or None (the general solver)."""
        return "spherical" if self.spherical else "parallel" if self.parallel_wrist else None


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
    """The structure of a (6, 5) table (module doc); ValueError for any other shape."""
    m = np.asarray(tcp_mdh, dtype=float)
    if m.shape != (6, 5):
        raise ValueError(f"tcp_mdh has shape {m.shape}; the 6R IK needs a (6, 5) table")
    ax = axes_from_mdh(m)
    p, u = ax.points_mm, ax.directions
    tol = np.sin(np.deg2rad(STRUCTURE_DEG))
    arm = abs(u[0] @ u[1]) < tol and np.linalg.norm(np.cross(u[1], u[2])) < tol
    wc, spread = _nearest_point(p[3:], u[3:])
    w56, gap56 = _nearest_point(p[4:], u[4:])
    axis4_par = bool(np.linalg.norm(np.cross(u[1], u[3])) < tol)
    spherical = bool(arm and spread < WRIST_MM)
    parallel = bool(
        arm
        and not spherical
        and axis4_par
        and abs(u[1] @ u[4]) < tol
        and np.linalg.norm(np.cross(u[4], u[5])) > tol
        and gap56 < WRIST_MM
    )
    wp = wc if spherical else w56
    heading = np.cross(u[0], u[1])
    for v in (wp - p[0], p[1] - p[0]):  # where the arm points; else where axis 2 is
        v = v - (v @ u[0]) * u[0] - (v @ u[1]) * u[1]
        if np.linalg.norm(v) > WRIST_MM:
            heading = v
            break
    n = np.linalg.norm(heading)
    heading = heading / n if n > 0 else np.array([1.0, 0.0, 0.0])
    return Structure(p, u, ax.T_base_flange, bool(arm), spherical, parallel, wp, axis4_par, heading)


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


def _shoulder(st: Structure, c: Array) -> tuple[Array, NDArray[np.bool_]]:
    """(n, 2) joint-1 solutions keeping the point c (n, 3) at its zero-pose offset along
    axis 2 (module doc), and where they exist (n,)."""
    p, u1, u2 = st.points_mm[0], st.directions[0], st.directions[1]
    h = (st.wrist_point_mm - p) @ u2
    A, B = (c - p) @ u2, (c - p) @ np.cross(u1, u2)
    rho = np.hypot(A, B)
    d = np.arccos(np.clip(h / np.where(rho > 0, rho, 1), -1, 1))
    phi = np.arctan2(B, A)
    return np.column_stack([phi + d, phi - d]), np.asarray(rho * (1 + REACH_SLACK) >= abs(h))


def _elbow(
    st: Structure, q1: Array, P_world: Array, P0: Array
) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Joints 2 and 3 (n, 2) each, both elbows, putting the zero-pose point P0 (3,) of link 3 at
    P_world (n, 3) after joint 1 = q1 (n,); and where they exist (n,)."""
    p, u = st.points_mm, st.directions
    s3 = float(np.sign(u[2] @ u[1]))
    e1, e2 = _planar(u[1])
    to2 = np.stack([e1, e2])
    P2, P3, C0 = to2 @ p[1], to2 @ p[2], to2 @ P0
    L2, L3 = np.linalg.norm(P3 - P2), np.linalg.norm(C0 - P3)
    psi0 = float(_angle2(C0 - P3) - _angle2(P3 - P2))
    c1 = np.einsum("nij,nj->ni", np.swapaxes(_rot(u[0], q1), 1, 2), P_world - p[0]) + p[0]
    C1 = c1 @ to2.T
    cpsi = (np.sum((C1 - P2) ** 2, axis=1) - L2**2 - L3**2) / (2 * L2 * L3)
    q2s, q3s = [], []
    for el in (1.0, -1.0):
        q3 = s3 * (el * np.arccos(np.clip(cpsi, -1, 1)) - psi0)
        ang = _angle2(C0 - P3)[None] + s3 * q3
        C = P3 + L3 * np.column_stack([np.cos(ang), np.sin(ang)])
        q2s.append(_angle2(C1 - P2) - _angle2(C - P2))
        q3s.append(q3)
    exists = np.asarray(np.abs(cpsi) <= 1.0 + REACH_SLACK, dtype=bool)
    return np.column_stack(q2s), np.column_stack(q3s), exists


def _closed_spherical(st: Structure, T: Array) -> tuple[Array, NDArray[np.bool_]]:
    n = len(T)
    u = st.directions
    R0 = st.T0_tcp[:3, :3]
    R = T[:, :3, :3]
    c = T[:, :3, 3] - R @ (R0.T @ (st.T0_tcp[:3, 3] - st.wrist_point_mm))
    Q1, ok1 = _shoulder(st, c)
    e1, e2 = _planar(u[1])
    w4, w5, w6 = u[3], u[4], u[5]
    b45 = w4 @ w5
    cr = np.cross(w4, w5)
    x = np.cross(w6, e1 if abs(w6 @ e1) < 0.9 else e2)
    x /= np.linalg.norm(x)
    q = np.full((n, 8, 6), np.nan)
    ok = np.zeros((n, 8), dtype=bool)
    for si in range(2):
        q1 = Q1[:, si]
        Q2, Q3, ok2 = _elbow(st, q1, c, st.wrist_point_mm)
        for ei in range(2):
            q2, q3 = Q2[:, ei], Q3[:, ei]
            M = np.swapaxes(_rot(u[0], q1) @ _rot(u[1], q2) @ _rot(u[2], q3), 1, 2) @ R @ R0.T
            target = M @ w6
            den = b45**2 - 1.0
            alpha = (b45 * (w5 @ w6) - target @ w4) / den
            beta = (b45 * (target @ w4) - w5 @ w6) / den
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
                q6 = _sp1(w6, np.broadcast_to(x, (n, 3)), N @ x)
                b = 4 * si + 2 * ei + wi
                q[:, b] = np.column_stack([q1, q2, q3, q4, q5, q6])
                ok[:, b] = ok1 & ok2 & (g2 >= -REACH_SLACK)
    return q, ok


def _closed_parallel(st: Structure, T: Array) -> tuple[Array, NDArray[np.bool_]]:
    n = len(T)
    p, u = st.points_mm, st.directions
    u1, u2, u5, u6 = u[0], u[1], u[4], u[5]
    s4 = float(np.sign(u[3] @ u2))
    s3 = float(np.sign(u[2] @ u2))
    R0, W0 = st.T0_tcp[:3, :3], st.wrist_point_mm
    Rq = T[:, :3, :3] @ R0.T  # link 6's turn from the zero pose
    W = T[:, :3, 3] + Rq @ (W0 - st.T0_tcp[:3, 3])
    Q1, ok1 = _shoulder(st, W)
    # u2 . Rot(u5, q5) u6 = a cos q5 + b sin q5 + c0
    a = u2 @ (u6 - (u5 @ u6) * u5)
    b = u2 @ np.cross(u5, u6)
    c0 = (u5 @ u6) * (u2 @ u5)
    r5 = float(np.hypot(a, b))
    e1, _ = _planar(u2)
    q = np.full((n, 8, 6), np.nan)
    ok = np.zeros((n, 8), dtype=bool)
    for si in range(2):
        q1 = Q1[:, si]
        R1 = _rot(u1, q1)
        M = np.swapaxes(R1, 1, 2) @ Rq  # = Rot(u2, q2 + s3 q3 + s4 q4) Rot(u5, q5) Rot(u6, q6)
        k = np.einsum("nij,j->ni", np.swapaxes(M, 1, 2), u2)  # M^T u2
        cw = (k @ u6 - c0) / r5
        for wi, ws in enumerate((1.0, -1.0)):
            q5 = np.arctan2(b, a) + ws * np.arccos(np.clip(cw, -1, 1))
            R5 = _rot(u5, q5)
            q6 = _sp1(u6, k, np.einsum("nji,j->ni", R5, u2))
            R234 = M @ np.swapaxes(R5 @ _rot(u6, q6), 1, 2)
            phi = _sp1(u2, np.broadcast_to(e1, (n, 3)), R234 @ e1)
            P4 = W - np.einsum("nij,nj->ni", R1 @ _rot(u2, phi), np.broadcast_to(W0 - p[3], (n, 3)))
            Q2, Q3, ok2 = _elbow(st, q1, P4, p[3])
            for ei in range(2):
                q2, q3 = Q2[:, ei], Q3[:, ei]
                q4 = s4 * (phi - q2 - s3 * q3)
                bi = 4 * si + 2 * ei + wi
                q[:, bi] = np.column_stack([q1, q2, q3, q4, q5, q6])
                ok[:, bi] = ok1 & ok2 & (np.abs(cw) <= 1.0 + REACH_SLACK)
    return q, ok


def configuration_flags(st: Structure | Array, q_rad: Array) -> NDArray[np.int64]:
    """(n, 3) shoulder, elbow, wrist flags (module doc) of joints q_rad (n, 6); zeros where the
    arm structure is absent. st : a :class:`Structure` or the (6, 5) table."""
    st = st if isinstance(st, Structure) else structure(st)
    q = np.atleast_2d(np.asarray(q_rad, dtype=float))
    n = len(q)
    if not st.arm:
        return np.zeros((n, 3), dtype=np.int64)
    p, u = st.points_mm, st.directions
    R2 = _rot(u[1], q[:, 1])
    R3 = R2 @ _rot(u[2], q[:, 2])
    R4 = R3 @ _rot(u[3], q[:, 3])
    R5 = R4 @ _rot(u[4], q[:, 4])
    P3 = p[1] + np.einsum("nij,j->ni", R2, p[2] - p[1])
    P4 = P3 + np.einsum("nij,j->ni", R3, p[3] - p[2])
    # joint 4 moves the wrist point unless it lies on axis 4 (spherical wrist); joint 5 never
    Pw = P4 + np.einsum("nij,j->ni", R4, st.wrist_point_mm - p[3])
    # shoulder: along the heading, both seen with joint 1 undone
    shoulder = np.sign((Pw - p[0]) @ st.heading)
    e1, e2 = _planar(u[1])
    to2 = np.stack([e1, e2])
    nxt = P4 if st.axis4_parallel else Pw
    v1 = (P3 - p[1]) @ to2.T
    v2 = (nxt - P3) @ to2.T
    elbow = np.sign(v1[:, 0] * v2[:, 1] - v1[:, 1] * v2[:, 0])
    z4 = np.einsum("nij,j->ni", R3, u[3])
    z5 = np.einsum("nij,j->ni", R4, u[4])
    z6 = np.einsum("nij,j->ni", R5, u[5])
    wrist = np.sign(np.einsum("ni,ni->n", np.cross(z4, z6), z5))
    flags = np.nan_to_num(np.column_stack([shoulder, elbow, wrist]), nan=1.0)
    flags[flags == 0] = 1  # exactly singular: call it positive
    return flags.astype(np.int64)


def branch_of(flags: NDArray[np.int64]) -> NDArray[np.int64]:
    """(n,) branch index 0..7 from (n, 3) flags (module doc)."""
    f = np.asarray(flags)
    return np.asarray(4 * (f[:, 0] < 0) + 2 * (f[:, 1] < 0) + (f[:, 2] < 0), dtype=np.int64)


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
    # Only the starts not yet converged are evaluated again: a converged one's q no longer
    # changes, so its result is the same as when the whole batch was iterated.
    rows = np.arange(len(q))
    for _ in range(iterations):
        T, J = pose_jacobian(tcp_mdh, q[rows])
        err_p = T_t[rows, :3, 3] - T[:, :3, 3]
        err_r = _rotation_error(T_t[rows, :3, :3], T[:, :3, :3])
        dp, dr = np.linalg.norm(err_p, axis=1), np.linalg.norm(err_r, axis=1)
        active = (dp > POSITION_TOL_MM) | (dr > ROTATION_TOL_RAD)
        if not active.any():
            break
        rows = rows[active]
        rhs = np.concatenate([err_p, err_r], axis=1)[active]
        try:
            step = np.linalg.solve(J[active], rhs[..., None])[..., 0]
        except np.linalg.LinAlgError:
            step = (np.linalg.pinv(J[active]) @ rhs[..., None])[..., 0]
        q[rows] += step
    T = fk_pose(tcp_mdh, q)
    dp = np.linalg.norm(T_t[:, :3, 3] - T[:, :3, 3], axis=1)
    dr = np.linalg.norm(_rotation_error(T_t[:, :3, :3], T[:, :3, :3]), axis=1)
    return q, dp, dr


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
class IKSolutions:
    """Every branch of every target, one slot per branch index.

    q_rad : (n, 8, 6) joint angles, rad (NaN where the branch does not exist);
    reachable : (n, 8) the branch exists and its FK matches the target;
    position_error_mm : (n, 8) |p_tcp(q) - p_target|, mm; rotation_error_rad : (n, 8) angle
    of ``R(q)^T R_target``, rad; within_limits : (n, 8) reachable and inside the joint limits
    given to :func:`solve_ik` (equal to ``reachable`` when none were given).
    Branch b has flags ``BRANCH_FLAGS[b]`` (shoulder, elbow, wrist).
    """

    q_rad: Array
    reachable: NDArray[np.bool_]
    position_error_mm: Array
    rotation_error_rad: Array
    within_limits: NDArray[np.bool_]


@dataclass(frozen=True)
class Branches:
    """Every solution found per target.

    q_rad : (n, K, 6) joints in (-pi, pi], NaN-padded; count : (n,) solutions per target;
    flags : (n, K, 3) configuration flags; branch : (n, K) branch index (-1 padding, and for
    tables without the arm structure); position_error_mm, rotation_error_rad : (n, K).
    """

    q_rad: Array
    count: NDArray[np.int64]
    flags: NDArray[np.int64]
    branch: NDArray[np.int64]
    position_error_mm: Array
    rotation_error_rad: Array


def _pack(st: Structure, q: Array, dp: Array, dr: Array, keep: NDArray[np.bool_]) -> Branches:
    """Branches from candidates (n, K, 6) with errors (n, K), keeping the ``keep`` ones first."""
    n = keep.shape[0]
    order = np.argsort(~keep, axis=1, kind="stable")
    rows = np.arange(n)[:, None]
    q, dp, dr, keep = q[rows, order], dp[rows, order], dr[rows, order], keep[rows, order]
    count = keep.sum(axis=1).astype(np.int64)
    Kc = max(int(count.max(initial=0)), 1)
    q, dp, dr, keep = q[:, :Kc], dp[:, :Kc], dr[:, :Kc], keep[:, :Kc]
    q = np.where(keep[..., None], _wrap(q), np.nan)
    dp, dr = np.where(keep, dp, np.nan), np.where(keep, dr, np.nan)
    flat = q.reshape(-1, 6)
    valid = keep.ravel()
    flags = np.zeros((n * Kc, 3), dtype=np.int64)
    branch = np.full(n * Kc, -1, dtype=np.int64)
    if valid.any() and st.arm:
        flags[valid] = configuration_flags(st, flat[valid])
        branch[valid] = branch_of(flags[valid])
    return Branches(q, count, flags.reshape(n, Kc, 3), branch.reshape(n, Kc), dp, dr)


def _distinct(q: Array, ok: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """(n, K) ok and not equal modulo 2 pi (``CLUSTER_RAD``) to an earlier ok one."""
    with np.errstate(invalid="ignore"):
        same = np.abs(_wrap(q[:, :, None] - q[:, None, :])).max(axis=3) < CLUSTER_RAD
    same &= ok[:, :, None] & ok[:, None, :]
    earlier = np.tril(np.ones(same.shape[1:], dtype=bool), -1)
    return ok & ~np.any(same & earlier, axis=2)


def _targets(T_base_tcp: Array) -> Array:
    T = np.asarray(T_base_tcp, dtype=float)
    if T.ndim == 2:
        T = T[None]
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T_base_tcp has shape {T.shape}; expected (n, 4, 4)")
    return T


def _closed_refined(
    tcp_mdh: Array, st: Structure, T: Array
) -> tuple[Array, Array, Array, NDArray[np.bool_]]:
    """Closed-form candidates refined on the real table: q (n, 8, 6), errors (n, 8), ok."""
    q0, exists = (_closed_spherical if st.spherical else _closed_parallel)(st, T)
    n = len(T)
    flat, flat_ok = q0.reshape(-1, 6), exists.ravel() & np.all(np.isfinite(q0.reshape(-1, 6)), 1)
    q = np.full_like(flat, np.nan)
    dp = np.full(len(flat), np.inf)
    dr = np.full(len(flat), np.inf)
    if flat_ok.any():
        q[flat_ok], dp[flat_ok], dr[flat_ok] = refine(
            tcp_mdh, np.repeat(T, 8, axis=0)[flat_ok], flat[flat_ok], iterations=30
        )
    ok = flat_ok & (dp <= TOL_MM) & (dr <= TOL_RAD)
    q8: Array = q.reshape(n, 8, 6)
    dp8: Array = dp.reshape(n, 8)
    dr8: Array = dr.reshape(n, 8)
    ok8: NDArray[np.bool_] = ok.reshape(n, 8)
    if st.spherical:
        _flipped_wrists(tcp_mdh, T, q8, dp8, dr8, ok8)
    return q8, dp8, dr8, ok8


WRIST_FLIP = np.array([0.0, 0.0, 0.0, np.pi, 0.0, np.pi])
FLIP_DAMPING = (None, 5.0, 1.0)
"""A lost wrist flip is refined from its seed directly, then from damped least squares
starts of these dampings (mm): near the singularity Newton's first step crosses it."""


def _past_singular_rad(tcp_mdh: Array, q_rad: Array) -> Array:
    """(n,) how far q5 is past the wrist singularity of the real table at q_rad (n, 6): the
    signed angle about axis 5 from axis 4 to axis 6, folded into [-pi/2, pi/2) (parallel or
    opposed axes are both singular). q5 = 0 on an ideal table; a calibrated table's
    singularity lies a little off it, where the flip of a solution close by must be seeded
    on the other side of it."""
    _, J = pose_jacobian(tcp_mdh, q_rad)
    u4, u5, u6 = J[:, 3:, 3], J[:, 3:, 4], J[:, 3:, 5]
    phi = np.arctan2(np.einsum("ij,ij->i", u5, np.cross(u4, u6)), np.einsum("ij,ij->i", u4, u6))
    return np.asarray((phi + np.pi / 2) % np.pi - np.pi / 2)


def _flipped_wrists(
    tcp_mdh: Array, T: Array, q: Array, dp: Array, dr: Array, ok: NDArray[np.bool_]
) -> None:
    """Near the wrist singularity (q5 ~ 0) both wrist candidates of a shoulder and elbow can
    refine to the same solution (the calibrated table's Newton steps across q5 = 0), losing
    the other. Seed the lost one, in place, with the found one's flip ``(q4 + pi, -q5,
    q6 + pi)`` (exact for a spherical wrist whose axis 6 is along axis 4 at q5 = 0) and keep
    it where it refines to a distinct solution."""
    partner = np.arange(8) ^ 1
    with np.errstate(invalid="ignore"):
        same = np.abs(_wrap(q - q[:, partner])).max(axis=2) < CLUSTER_RAD
    lost = ok[:, partner] & (~ok | (same & (np.arange(8) % 2 == 1)))
    rows, slots = np.nonzero(lost)
    if rows.size == 0:
        return
    found = q[rows, partner[slots]]
    seed = found + WRIST_FLIP
    seed[:, 4] = found[:, 4] - 2.0 * _past_singular_rad(tcp_mdh, found)
    for damping in FLIP_DAMPING:  # Newton alone first, then damped starts: its basin is small
        start = seed if damping is None else _dls(tcp_mdh, T[rows], seed, 40, damping)
        q_f, dp_f, dr_f = refine(tcp_mdh, T[rows], start, iterations=30)
        with np.errstate(invalid="ignore"):
            distinct = np.abs(_wrap(q_f - found)).max(axis=1) >= CLUSTER_RAD
        good = (dp_f <= TOL_MM) & (dr_f <= TOL_RAD) & distinct
        r, b = rows[good], slots[good]
        q[r, b], dp[r, b], dr[r, b], ok[r, b] = q_f[good], dp_f[good], dr_f[good], True
        rows, slots, seed, found = rows[~good], slots[~good], seed[~good], found[~good]
        if rows.size == 0:
            return


def solve_closed_form(tcp_mdh: Array, T_base_tcp: Array) -> Branches:
    """Every closed-form solution, refined on the real table; ValueError without a closed form."""
    st = structure(tcp_mdh)
    if st.closed_form is None:
        raise ValueError(
            "tcp_mdh: no closed form: it needs axis 1 at right angles to axis 2, axes 2 and 3 "
            "parallel, and axes 4-6 meeting or axis 4 parallel to them with axes 5 and 6 "
            "meeting; use solve_general"
        )
    T = _targets(T_base_tcp)
    q, dp, dr, ok = _closed_refined(tcp_mdh, st, T)
    return _pack(st, q, dp, dr, _distinct(q, ok))


def solve_general(
    tcp_mdh: Array, T_base_tcp: Array, seeds: int = 96, rng_seed: int = 0
) -> Branches:
    """Every branch found from ``seeds`` starts per target (module doc), any 6R table."""
    st = structure(tcp_mdh)
    T = _targets(T_base_tcp)
    n = len(T)
    starts = np.random.default_rng(rng_seed).uniform(-np.pi, np.pi, (seeds, 6))
    T_rep = np.repeat(T, seeds, axis=0)
    q = _dls(tcp_mdh, T_rep, np.tile(starts, (n, 1)), iterations=40, damping=5.0)
    q, dp, dr = refine(tcp_mdh, T_rep, q, iterations=30)
    ok = (dp <= TOL_MM) & (dr <= TOL_RAD)
    q, dp, dr, ok = (
        _wrap(q).reshape(n, seeds, 6),
        dp.reshape(n, seeds),
        dr.reshape(n, seeds),
        ok.reshape(n, seeds),
    )
    return _pack(st, q, dp, dr, _distinct(q, ok))


def solve(tcp_mdh: Array, T_base_tcp: Array, seeds: int = 96) -> Branches:
    """Every solution: the closed form where the structure has one, else the general solver."""
    if structure(tcp_mdh).closed_form is not None:
        return solve_closed_form(tcp_mdh, T_base_tcp)
    return solve_general(tcp_mdh, T_base_tcp, seeds)


def fk_check(tcp_mdh: Array, T_base_tcp: Array, b: Branches) -> tuple[float, float]:
    """Largest position (mm) and rotation (rad) error of every solution's FK to its target."""
    T = _targets(T_base_tcp)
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


def _turn_range(q: Array, lim: Array) -> tuple[Array, Array]:
    """Smallest and largest k with ``q + 2 pi k`` inside the limits (per entry)."""
    with np.errstate(invalid="ignore"):
        k_lo = np.ceil((lim[:, 0] - q) / (2 * np.pi) - 1e-12)
        k_hi = np.floor((lim[:, 1] - q) / (2 * np.pi) + 1e-12)
    return k_lo, k_hi


def nearest_turn(q_rad: Array, seed_q_rad: Array, joint_limits_rad: Array) -> Array:
    """The copy of each joint 360 deg turns away from q_rad (..., 6) that lies inside the limits
    (6, 2) and nearest the seed (..., 6), rad; NaN where no copy is inside."""
    q = np.asarray(q_rad, dtype=float)
    lim = np.asarray(joint_limits_rad, dtype=float)
    k_lo, k_hi = _turn_range(q, lim)
    with np.errstate(invalid="ignore"):
        k = np.clip(np.round((np.asarray(seed_q_rad, dtype=float) - q) / (2 * np.pi)), k_lo, k_hi)
        return np.where(k_lo <= k_hi, q + 2 * np.pi * k, np.nan)


def turn_variants(q_rad: Array, joint_limits_rad: Array) -> Array:
    """(m, 6) every copy of one configuration q_rad (6,) with joints turned by whole turns that
    lies inside the limits (6, 2) (same pose, same flags; empty when none is inside)."""
    q = np.asarray(q_rad, dtype=float)
    k_lo, k_hi = _turn_range(q, np.asarray(joint_limits_rad, dtype=float))
    if np.any(~(k_lo <= k_hi)):
        return np.zeros((0, len(q)))
    ks = [np.arange(lo, hi + 1) for lo, hi in zip(k_lo, k_hi, strict=True)]
    return np.array([q + 2 * np.pi * np.array(k) for k in itertools.product(*ks)])


def solve_ik(
    tcp_mdh: Array,
    T_base_tcp: Array,
    tol_mm: float = TOL_MM,
    joint_limits_rad: Array | None = None,
    seeds: int = 32,
) -> IKSolutions:
    """Every IK branch of every target in its slot (branch index), exact for the given
    (possibly calibrated) table with the arm structure.

    tcp_mdh : (6, 5) TCP model in mm / rad (rod folded in, see ``Rod.tcp_mdh``);
    T_base_tcp : (n, 4, 4) target TCP frames in the base frame, mm.
    joint_limits_rad : (6, 2) lower / upper limits, rad (``Robot.joint_limits_rad``): a slot
    holds the copy of its solution inside them when the (-180, 180] one is outside.
    The closed form where the structure has one, else the general solver (``seeds`` starts).
    A branch is reachable when the refined pose matches to ``tol_mm`` (and 1e-9 rad).
    """
    st = structure(tcp_mdh)
    if not st.arm:
        raise ValueError(
            "tcp_mdh: the IK branches need axis 1 at right angles to axis 2 and axes 2, 3 "
            "parallel (every industrial 6R preset has them) to be named"
        )
    T = _targets(T_base_tcp)
    n = len(T)
    q = np.full((n, N_BRANCHES, 6), np.nan)
    dp = np.full((n, N_BRANCHES), np.inf)
    dr = np.full((n, N_BRANCHES), np.inf)
    if st.closed_form is not None:
        qc, dpc, drc, okc = _closed_refined(tcp_mdh, st, T)
        ok = okc | ((dpc <= tol_mm) & (drc <= TOL_RAD))
        cand_q, cand_dp, cand_dr = qc, dpc, drc
        slot = np.full((n, 8), -1, dtype=np.int64)
        if ok.any():
            slot[ok] = branch_of(configuration_flags(st, qc[ok]))
    else:
        b = solve_general(tcp_mdh, T, seeds)
        cand_q, cand_dp, cand_dr, slot = (
            b.q_rad,
            b.position_error_mm,
            b.rotation_error_rad,
            b.branch,
        )
    # fill slots in reverse, so the first candidate of a slot wins
    for j in range(cand_q.shape[1] - 1, -1, -1):
        rows = np.flatnonzero(slot[:, j] >= 0)
        s = slot[rows, j]
        q[rows, s], dp[rows, s], dr[rows, s] = cand_q[rows, j], cand_dp[rows, j], cand_dr[rows, j]
    q = _wrap(q)
    reach = ~np.isnan(q[..., 0])
    inside = reach.copy()
    if joint_limits_rad is not None:
        lim = np.asarray(joint_limits_rad, dtype=float)
        if lim.shape != (6, 2):
            raise ValueError(f"joint_limits_rad has shape {lim.shape}; expected (6, 2), rad")
        moved = nearest_turn(q, np.zeros_like(q), lim)
        with np.errstate(invalid="ignore"):
            inside &= np.all(np.isfinite(moved), axis=2)
        q = np.where(inside[..., None], moved, q)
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
