"""The four comparison methods of the paper's Fig. S3, simulated and identified on a
:class:`~multical.simulate.robot.VirtualRobot` (MultiCal itself is :func:`multical.calibrate`).

- **3DM** (laser tracker + one SMR at the ball): ball centres in the tracker frame. Its
  identification is Eq. 10 with the tracker for W, so it is the core solver
  (:func:`multical.identify.solver.solve`) with a one-point "fixture".
- **6DM** (tracker + a triangular artifact of three SMRs on the flange): three points per
  configuration, i.e. the full pose; unknowns are the point set plus the tool orientation
  (alpha_N, beta_N) and the tracker pose.
- **1DM** (one wire-draw encoder anchored at a fixed point B): the distance to the ball up to
  the encoder's zero; unknowns are the point set, B and the zero.
- **CPA**: see :mod:`multical.simulate.cpa`.

Noise: ``sigma1_mm`` on each measured coordinate (or length), ``sigma2_rad`` on each joint:
the robot really sits at the commanded joints plus ``sigma2`` noise while the commanded (and
recorded) joints are what identification uses. Residuals are ``model - measured`` in mm with
analytic Jacobians built from :func:`multical.kinematics.mdh.jacobian_from_chain`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from multical.identify.design import pose_columns
from multical.identify.parameters import (
    POSE_NAMES,
    default_error_mask,
    error_names,
    physical_scale,
)
from multical.identify.solver import solve
from multical.kinematics.mdh import (
    ALPHA,
    BETA,
    THETA,
    Chain,
    chain,
    fk_tcp,
    jacobian_from_chain,
)
from multical.kinematics.transforms import (
    apply_T,
    exp_so3,
    from_rpy_rad,
    inv_T,
    kabsch,
    make_T,
    skew,
)
from multical.simulate.robot import VirtualRobot
from multical.simulate.session import workspace_configurations

Array = NDArray[np.float64]

METHODS = ("multical", "3dm", "6dm", "1dm", "cpa")
"""The five methods of the study, in the paper's order of discussion."""


def default_T_base_tracker() -> Array:
    """A tracker 2.3 m in front of the robot, 0.3 m below its base frame, facing it."""
    return make_T(from_rpy_rad(np.deg2rad([0.4, -0.3, 172.0])), [2300.0, 350.0, -300.0])


ARTIFACT_TCP_MM = np.array(
    [[100.0 * np.cos(a), 100.0 * np.sin(a), 0.0] for a in np.deg2rad([0.0, 120.0, 240.0])]
)
"""(3, 3) the 6DM artifact's three SMRs in the TCP frame: a triangle of 100 mm radius."""


@dataclass(frozen=True)
class MethodNoise:
    """sigma1_mm : measurement noise per coordinate or length, mm; sigma2_rad : joint noise."""

    sigma1_mm: float = 0.01
    sigma2_rad: float = 0.0


@dataclass(frozen=True)
class Identified:
    """The outcome of one method: the identified TCP model (N, 5), mm/rad, and solver facts."""

    method: str
    tcp_mdh: Array
    n_configurations: int
    n_equations: int
    success: bool
    iterations: int


# --- Jacobians of points and axes attached to the chain -------------------------------------


def rotation_jacobian(ch: Chain) -> Array:
    """(n, 3, 5N) rotation of the TCP frame per MDH parameter (rad/rad; zero for d and a).

    theta_i turns the distal chain about z_{i-1}, alpha_i about the intermediate x axis,
    beta_i about y_i (the same axes as in :func:`multical.kinematics.mdh.jacobian_from_chain`).
    """
    fr = ch.frames
    N, n = fr.shape[0] - 1, fr.shape[2]
    Jw = np.zeros((N, 5, 3, n))
    Jw[:, THETA] = fr[:N, :, :, 2]
    Jw[:, ALPHA] = ch.x_mid
    Jw[:, BETA] = fr[1:, :, :, 1]
    return np.transpose(Jw.reshape(5 * N, 3, n), (2, 1, 0))


_cross_matrix = skew  # [w]_x of vectors w (..., 3): multical.kinematics.transforms.skew


def attached_points(mdh: Array, q_rad: Array, s_tcp_mm: Array) -> tuple[Array, Array]:
    """Points fixed in the TCP frame and their MDH Jacobian.

    mdh : (N, 5); q_rad : (n, N); s_tcp_mm : (m, 3) points in the TCP frame, mm.
    Returns p_base (n, m, 3) mm and J (n, m, 3, 5N): ``dp = dp_tcp + omega x (R s)``.
    """
    ch = chain(mdh, q_rad)
    J_tcp = np.transpose(jacobian_from_chain(ch), (2, 1, 0))  # (n, 3, 5N)
    Jw = rotation_jacobian(ch)
    R = np.transpose(ch.frames[-1, :, :, :3], (1, 0, 2))  # (n, 3, 3)
    w = np.einsum("nij,mj->nmi", R, s_tcp_mm)  # (n, m, 3)
    p = ch.tcp_base[:, None, :] + w
    J = J_tcp[:, None] - _cross_matrix(w) @ Jw[:, None]
    return p, J


# --- a small Levenberg-Marquardt over (errors, pose) ---------------------------------------

Problem = Callable[[Array, Array, Array], tuple[Array, Array]]


_pose_columns = pose_columns  # the identification's own (multical.identify.design)


def levenberg_marquardt(
    fun: Problem,
    k: int,
    R0: Array,
    t0: Array,
    scale: Array,
    max_iterations: int = 60,
    step_tol_mm: float = 1e-9,
) -> tuple[Array, Array, Array, bool, int]:
    """Minimise ``|r|^2`` over k errors and a pose ``(R, t)`` updated on the manifold.

    fun(e, R, t) -> (r (m,), J (m, k + 6)) with pose columns (omega, v) last;
    scale : (k + 6,) parameter scale (mm per unit) for the step tolerance.
    Returns (e, R, t, success, iterations).
    """
    e, R, t = np.zeros(k), np.asarray(R0, float), np.asarray(t0, float)
    r, J = fun(e, R, t)
    cost = float(r @ r)
    lam = 1e-4
    for it in range(1, max_iterations + 1):
        A, g = J.T @ J, J.T @ r
        d = np.maximum(A.diagonal(), 1e-30)
        try:
            delta = -np.linalg.solve(A + lam * np.diag(d), g)
        except np.linalg.LinAlgError:
            lam *= 10
            continue
        e2, R2, t2 = e + delta[:k], exp_so3(delta[k : k + 3]) @ R, t + delta[k + 3 :]
        r2, J2 = fun(e2, R2, t2)
        cost2 = float(r2 @ r2)
        if cost2 <= cost:
            small = float(np.max(np.abs(delta) * scale)) < step_tol_mm
            e, R, t, r, J, cost = e2, R2, t2, r2, J2, cost2
            lam = max(lam / 3, 1e-12)
            if small:
                return e, R, t, True, it
        else:
            if float(np.max(np.abs(delta) * scale)) < step_tol_mm:
                return e, R, t, True, it
            lam *= 4
    return e, R, t, False, max_iterations


def _with_errors(mdh0: Array, sel: NDArray[np.int64], e: Array) -> Array:
    m = mdh0.ravel().copy()
    m[sel] += e
    return m.reshape(mdh0.shape)


# --- the three tracker-like methods ---------------------------------------------------------


def _actual(q_cmd: Array, noise: MethodNoise, rng: np.random.Generator) -> Array:
    if noise.sigma2_rad > 0:
        return q_cmd + rng.normal(0, noise.sigma2_rad, q_cmd.shape)
    return q_cmd


def _noisy(x: Array, sd: float, rng: np.random.Generator) -> Array:
    return x + rng.normal(0, sd, x.shape) if sd > 0 else x


def identify_3dm(
    virtual: VirtualRobot,
    n_configurations: int,
    noise: MethodNoise,
    rng: np.random.Generator,
    T_base_tracker: Array | None = None,
) -> Identified:
    """Ball centres over the workspace measured in the tracker frame; Eq. 10 via the core."""
    T = default_T_base_tracker() if T_base_tracker is None else T_base_tracker
    nominal = virtual.nominal_tcp_mdh
    q = workspace_configurations(virtual.robot, n_configurations, rng, nominal)
    ball = virtual.ball_base_mm(_actual(q, noise, rng))
    p_tracker = _noisy(apply_T(inv_T(T), ball), noise.sigma1_mm, rng)
    mask = default_error_mask(nominal).ravel()
    names = [n for n, m in zip(error_names(len(nominal)), mask, strict=True) if m]
    out = solve(nominal, mask, q, p_tracker, np.zeros(len(q), np.int64), names + list(POSE_NAMES))
    return Identified(
        "3dm",
        _with_errors(nominal, np.flatnonzero(mask), out.errors),
        len(q),
        3 * len(q),
        out.success,
        out.iterations,
    )


def pose_error_mask(tcp_mdh: Array) -> NDArray[np.bool_]:
    """(N, 5) errors a full-pose measurement identifies: the point set plus alpha_N and beta_N
    (the tool's orientation, which a point cannot see)."""
    mask = default_error_mask(tcp_mdh)
    mask[-1, [ALPHA, BETA]] = True
    return mask


def identify_6dm(
    virtual: VirtualRobot,
    n_configurations: int,
    noise: MethodNoise,
    rng: np.random.Generator,
    T_base_tracker: Array | None = None,
    artifact_tcp_mm: Array = ARTIFACT_TCP_MM,
) -> Identified:
    """Three SMRs of a rigid artifact on the flange (the full pose) per configuration."""
    T = default_T_base_tracker() if T_base_tracker is None else T_base_tracker
    nominal = virtual.nominal_tcp_mdh
    q = workspace_configurations(virtual.robot, n_configurations, rng, nominal)
    q_act = virtual.link_angles_rad(_actual(q, noise, rng))
    p_true, _ = attached_points(virtual.tcp_mdh, q_act, artifact_tcp_mm)  # the artifact is stiff
    T_tracker_base = inv_T(T)
    in_tracker = np.einsum("ij,nmj->nmi", T_tracker_base[:3, :3], p_true) + T_tracker_base[:3, 3]
    meas = _noisy(in_tracker, noise.sigma1_mm, rng)  # (n, 3, 3) SMRs in the tracker frame, mm
    mask = pose_error_mask(nominal).ravel()
    sel = np.flatnonzero(mask)
    k = len(sel)
    m_flat = meas.reshape(-1, 3)

    def fun(e: Array, R: Array, t: Array) -> tuple[Array, Array]:
        p, J = attached_points(_with_errors(nominal, sel, e), q, artifact_tcp_mm)
        w = m_flat @ R.T
        r = p.reshape(-1, 3) - (w + t)
        Jf = np.concatenate([J.reshape(-1, 3, J.shape[-1])[:, :, sel], _pose_columns(w)], axis=-1)
        return r.ravel(), Jf.reshape(-1, k + 6)

    p0, _ = attached_points(nominal, q, artifact_tcp_mm)
    T0 = kabsch(m_flat, p0.reshape(-1, 3))
    e, *_rest, ok, it = levenberg_marquardt(fun, k, T0[:3, :3], T0[:3, 3], physical_scale(mask))
    return Identified("6dm", _with_errors(nominal, sel, e), len(q), meas.size, ok, it)


def default_wire_anchor_base_mm() -> Array:
    """Where the 1DM wire encoder is anchored: on the floor 1.2 m in front of the robot, mm."""
    return np.array([1200.0, 200.0, -400.0])


def identify_1dm(
    virtual: VirtualRobot,
    n_configurations: int,
    noise: MethodNoise,
    rng: np.random.Generator,
    anchor_base_mm: Array | None = None,
    anchor_guess_error_mm: float = 5.0,
) -> Identified:
    """Wire lengths from a fixed anchor B to the ball, up to the encoder's zero offset.

    Unknowns: the point error set, B (3) and the zero (1); B starts ``anchor_guess_error_mm``
    off (it is placed by hand and measured roughly), the zero from the nominal model.
    """
    B = default_wire_anchor_base_mm() if anchor_base_mm is None else np.asarray(anchor_base_mm)
    zero_true = 250.0  # the encoder reads the length minus this, mm
    nominal = virtual.nominal_tcp_mdh
    q = workspace_configurations(virtual.robot, n_configurations, rng, nominal)
    ball = virtual.ball_base_mm(_actual(q, noise, rng))
    length = _noisy(np.linalg.norm(ball - B, axis=1) - zero_true, noise.sigma1_mm, rng)
    mask = default_error_mask(nominal).ravel()
    sel = np.flatnonzero(mask)
    k = len(sel)

    def fun(x: Array) -> tuple[Array, Array]:
        ch = chain(_with_errors(nominal, sel, x[:k]), q)
        p = ch.tcp_base
        J = np.transpose(jacobian_from_chain(ch)[sel], (2, 1, 0))  # (n, 3, k)
        diff = p - x[k : k + 3]
        dist = np.linalg.norm(diff, axis=1)
        u = diff / dist[:, None]
        r = dist - x[k + 3] - length
        Jr = np.concatenate([np.einsum("ni,nik->nk", u, J), -u, -np.ones((len(q), 1))], axis=1)
        return r, Jr

    B0 = B + rng.normal(0, anchor_guess_error_mm / np.sqrt(3), 3)
    zero0 = float(np.mean(np.linalg.norm(fk_tcp(nominal, q) - B0, axis=1) - length))
    x0 = np.concatenate([np.zeros(k), B0, [zero0]])
    x, ok, it = _lm_flat(fun, x0, np.concatenate([physical_scale(mask, False), np.ones(4)]))
    return Identified("1dm", _with_errors(nominal, sel, x[:k]), len(q), len(q), ok, it)


def _lm_flat(
    fun: Callable[[Array], tuple[Array, Array]],
    x0: Array,
    scale: Array,
    max_iterations: int = 100,
    step_tol_mm: float = 1e-9,
) -> tuple[Array, bool, int]:
    """Levenberg-Marquardt over a flat vector (Marquardt scaling)."""
    x = np.asarray(x0, float)
    r, J = fun(x)
    cost, lam = float(r @ r), 1e-4
    for it in range(1, max_iterations + 1):
        A, g = J.T @ J, J.T @ r
        d = np.maximum(A.diagonal(), 1e-30)
        delta = -np.linalg.solve(A + lam * np.diag(d), g)
        small = float(np.max(np.abs(delta) * scale)) < step_tol_mm
        r2, J2 = fun(x + delta)
        cost2 = float(r2 @ r2)
        if cost2 <= cost:
            x, r, J, cost = x + delta, r2, J2, cost2
            lam = max(lam / 3, 1e-12)
        else:
            lam *= 4
        if small:
            return x, True, it
    return x, False, max_iterations
