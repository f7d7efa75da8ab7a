"""Identification of the MDH errors and the device pose (digest Section 3, Eq. 4-10).

Pipeline: nominal FK and Jacobian -> initial ``T_base_W`` (Kabsch, or the paper's Eq. 4-5) ->
rank analysis of the identification Jacobian -> linearised error step (Eq. 9) ->
Levenberg-Marquardt over the errors and the 6D pose (Eq. 10) with the analytic Jacobian.

Residual (3n,), config-major: ``r = f(q, e) - T_base_W p_W`` (mm), optionally whitened by a
:class:`~multical.identify.noise.NoiseModel`. The pose is updated on the manifold:
``R <- Exp(omega) R``, ``t <- t + v``; so d r / d omega = [R p_W]_x and d r / d v = -I.

Speed: the problem is nearly linear (errors are ~1e-3 of the link lengths). After the
linearised step the Jacobian is re-evaluated (usually a few um from the solution) and then
frozen while the gain ratio (actual / predicted cost decrease) stays within 25 % of 1;
convergence is only declared with a Jacobian taken within ``_JACOBIAN_REUSE_MM`` of the
solution, so the answer is the exact optimum's (``scipy.optimize.least_squares``' to 1e-9).
Typical TX90 solve: 4 FK evaluations, 3 of them with the Jacobian, by the fused small-batch
kinematics of :mod:`multical.kinematics.twists` (the compliant model keeps its own); the
normal matrix of the final Jacobian is handed on for the covariance (``SolveOutput.normal``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from multical.identify.identifiability import Identifiability, analyse
from multical.identify.initial import initial_frame
from multical.identify.options import SolverOptions
from multical.identify.parameters import default_error_mask, physical_scale
from multical.kinematics.mdh import THETA
from multical.kinematics.twists import release, small_batch

if TYPE_CHECKING:
    from multical.identify.compliance import CompliantModel

Array = NDArray[np.float64]


@dataclass
class SolveOutput:
    errors: Array  # (k,) identified errors, mm / rad
    R_base_W: Array
    t_base_W_mm: Array
    residual_mm: Array  # (n, 3) unweighted, f(q, e) - T p_W
    J: Array  # (3n, k + 6) at the solution, weighted if a noise model is given
    r: Array  # (3n,) at the solution, weighted if a noise model is given
    identifiability: Identifiability
    normal: Array | None
    """(r, r) ``Jr^T Jr`` of J reduced to the identified basis (J itself when full rank), or
    None if J changed after it was last formed: what the covariance inverts."""
    iterations: int
    n_fk: int
    n_jacobian: int
    blind_axes_W: Array  # (m, 3) axes about which the readings cannot fix W's orientation
    success: bool
    message: str
    T_initial: Array


MIN_LEVER_MM = 1.0
"""W's orientation about an axis is taken as unidentifiable when the readings spread less than
this (RMS, mm) perpendicular to it: aligned readings at one mounting position (um apart) do
not fix it, whatever the nominal TCPs' mm scatter makes the design Jacobian suggest."""


def _middle_eigenvalue(S: Array) -> float:
    """Middle eigenvalue of a symmetric (3, 3) matrix, in closed form (Smith 1961: the
    eigenvalues of ``q I + p B`` are ``q + 2 p cos(acos(det(B) / 2) / 3 + 2 pi k / 3)``)."""
    (a, b, c), (_, d, e), (_, _, f) = S.tolist()
    off = b * b + c * c + e * e
    q = (a + d + f) / 3.0
    if off == 0.0:
        return sorted((a, d, f))[1]
    p = math.sqrt(((a - q) ** 2 + (d - q) ** 2 + (f - q) ** 2 + 2.0 * off) / 6.0)
    A, D, F = (a - q) / p, (d - q) / p, (f - q) / p
    B, C, E = b / p, c / p, e / p
    r = 0.5 * (A * (D * F - E * E) - B * (B * F - E * C) + C * (B * E - D * C))
    phi = math.acos(min(1.0, max(-1.0, r))) / 3.0
    largest = q + 2.0 * p * math.cos(phi)
    smallest = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    return 3.0 * q - largest - smallest


def unobservable_rotation_axes(p_W: Array) -> Array:
    """(m, 3) unit axes in W about which the readings p_W (n, 3) cannot fix W's orientation.

    Principal axes of the readings' spread; an axis is blind when the spread along both other
    axes is below MIN_LEVER_MM.
    """
    n = max(len(p_W), 1)
    centred = p_W - np.add.reduce(p_W, axis=0) / n  # = p_W.mean(axis=0), without its wrapper
    # Screen with the (3, 3) scatter's middle eigenvalue in closed form (an SVD or eigvalsh
    # call costs ~10x more here): no axis is blind when the second-largest spread clears the
    # limit by 10 % plus 1e-6 of the largest eigenvalue (the closed form's error was below
    # 1e-8 of it on 20,000 random and degenerate matrices); otherwise decide (and name the
    # axes) from the SVD as always.
    if len(p_W) >= 3:
        S = centred.T @ centred
        margin = n * (1.1 * MIN_LEVER_MM) ** 2 + 1e-6 * float(S.trace())
        if _middle_eigenvalue(S) > margin:
            return np.zeros((0, 3))
    _, sv, Vt = np.linalg.svd(centred, full_matrices=False)
    rms = np.zeros(3)
    rms[: sv.size] = sv / np.sqrt(max(len(p_W), 1))
    axes = np.zeros((3, 3))
    axes[: Vt.shape[0]] = Vt
    blind = [i for i in range(3) if max(rms[j] for j in range(3) if j != i) < MIN_LEVER_MM]
    return axes[blind]


_GAUSS_NEWTON_LAMBDA = 1e-4
"""Relative damping below which a Levenberg-Marquardt step is essentially Gauss-Newton."""
_GTOL = 1e-6
"""Largest cosine between the residual and a Jacobian column at a stationary point."""

_JACOBIAN_REUSE_MM = 1e-4
"""The final Jacobian (covariance, convergence test) may come from a point this close to the
solution (mm at the TCP). A stale Jacobian moves the point where the iteration stops: taken
0.01 mm away it left the parameters up to 5e-8 (mm, rad) from the exact optimum; within 1e-4 mm
they are at it to ~1e-11 (tests/identify/test_least_squares_reference.py holds 1e-9)."""


class _Problem:
    """Fixed data of one identification; evaluation mutates only the buffers of its
    kinematics (``small``, given back to the pool when :func:`solve` ends)."""

    def __init__(
        self,
        tcp_mdh: Array,
        flat_mask: NDArray[np.bool_],
        q_rad: Array,
        p_W: Array,
        position_index: NDArray[np.int64],
        compliance: CompliantModel | None = None,
    ) -> None:
        self.mdh0 = np.asarray(tcp_mdh, dtype=float)
        self.sel = np.asarray(flat_mask).ravel().nonzero()[0]  # np.flatnonzero, unwrapped
        # Unknowns: the selected MDH errors, then the compliant model's (its Jacobian rows
        # follow the 5N MDH rows).
        self.compliance = compliance
        if compliance is None:
            self.cols = self.sel
        else:
            m = compliance.n_params
            self.cols = np.concatenate([self.sel, self.mdh0.size + np.arange(m)])
        self.q = q_rad
        self.p_W = p_W
        self.position_index = position_index
        self.n = q_rad.shape[0]
        self.W: Array | None = None
        # The fused FK + Jacobian of these joint angles (the geometric model).
        self.small = None if compliance is not None else small_batch(q_rad, self.sel)

    def mdh(self, e: Array | None) -> Array:
        """(N, 5) the model with errors e (None: the nominal one, not a copy)."""
        if e is None:
            return self.mdh0
        m = self.mdh0.ravel().copy()
        m[self.sel] += e[: len(self.sel)]
        return m.reshape(self.mdh0.shape)

    def tcp(self, e: Array) -> Array:
        """(n, 3) model ball centre in the base frame, mm."""
        if self.compliance is not None:
            return self.compliance.evaluate(self.mdh(e), self.q, e[len(self.sel) :], False)[0]
        assert self.small is not None
        return self.small.tcp(self.mdh(e))

    def raw_residual(self, tcp: Array, R: Array, t: Array) -> Array:
        return tcp - (self.p_W @ R.T + t)

    def weigh(self, x: Array) -> Array:
        return x if self.W is None else self.W @ x

    def full_jacobian(self, e: Array | None) -> tuple[Array, Array]:
        """TCP (n, 3) and the error Jacobian at e, for :meth:`jacobian`.

        Geometric model: a new (3n, k + 6) array with the error columns written (the fused
        small-batch kinematics), the pose columns left for :meth:`jacobian`. Compliant model:
        the Jacobian over every MDH parameter (5N, 3, n), then over the compliant model's
        unknowns (m, 3, n).
        """
        if self.compliance is not None:
            e = np.zeros(len(self.cols)) if e is None else e
            tcp, J = self.compliance.evaluate(self.mdh(e), self.q, e[len(self.sel) :])
            assert J is not None
            return tcp, J
        assert self.small is not None
        k = len(self.cols)
        J = np.empty((3 * self.n, k + 6))
        return self.small.tcp_jacobian(self.mdh(e), J[:, :k]), J

    def joint_jacobian(self, Je: Array) -> Array:
        """(n, 3, N) d TCP / d q of the last :meth:`full_jacobian` (whose result is Je)."""
        if Je.ndim == 2:
            assert self.small is not None
            return self.small.joint_jacobian()
        return np.transpose(Je[THETA : self.mdh0.size : 5], (2, 1, 0))

    def jacobian(
        self,
        Je: Array,
        R: Array,
        w_base: Array | None = None,
        weighted: bool = True,
        w: Array | None = None,
    ) -> Array:
        """(3n, k + 6): error columns (selected) then pose columns (omega, v).

        ``Je`` is :meth:`full_jacobian`'s (3n, k + 6) (its pose columns are written here, in
        place, unless ``w_base`` is given: then on a copy) or a Jacobian over every
        parameter (5N [+ m], 3, n), gathered into a new array.
        ``w_base`` (n, 3) replaces ``R p_W`` in the pose columns: passing the model TCP minus
        t gives the design Jacobian of the noise-free problem (see :func:`solve`).
        ``weighted`` applies the noise model's whitening (if any). ``w`` (n, 3): ``p_W R^T``
        if the caller has it.
        """
        n, k = self.n, len(self.cols)
        if Je.ndim == 2:
            J = Je if w_base is None else Je.copy()
        else:
            J = np.empty((3 * n, k + 6))
            J.reshape(n, 3, k + 6)[:, :, :k] = Je[self.cols].T  # (k, 3, n) -> (n, 3, k)
        if w_base is None:
            w_base = self.p_W @ R.T if w is None else w
        _set_pose_columns(J.reshape(n, 3, k + 6), w_base)
        return self.weigh(J) if weighted else J


_DEFAULT_OPTIONS = SolverOptions()


def _priority(
    tcp_mdh: Array, flat_mask: NDArray[np.bool_], k: int
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """The rank analysis's column priority (pose, default errors, other unknowns) and which
    of the k + 6 columns are errors (droppable): of the nominal model's structure only."""
    mask = np.asarray(flat_mask, dtype=bool)
    return _priority_of(tcp_mdh.tobytes(), tcp_mdh.shape, mask.tobytes(), k)


@lru_cache(maxsize=64)
def _priority_of(
    mdh_bytes: bytes, shape: tuple[int, ...], mask_bytes: bytes, k: int
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    mdh = np.frombuffer(mdh_bytes).reshape(shape)
    sel = np.flatnonzero(np.frombuffer(mask_bytes, dtype=bool))
    preferred = default_error_mask(mdh).ravel()[sel]
    preferred = np.concatenate([preferred, np.ones(k - len(sel), dtype=bool)])
    priority = np.concatenate(
        [np.arange(k, k + 6), np.nonzero(preferred)[0], np.nonzero(~preferred)[0]]
    )
    is_error = np.arange(k + 6) < k
    priority.flags.writeable = is_error.flags.writeable = False
    return priority, is_error


_SKEW = np.zeros((3, 9))
"""``w @ _SKEW`` is ``[w]_x`` (flattened row-major) for rows w (n, 3): one small GEMM whose
every output is one of w's entries times +-1 plus zeros, so exactly the matrix that
:func:`~multical.identify.design.pose_columns` writes entry by entry."""
_SKEW[2, 1], _SKEW[1, 2], _SKEW[2, 3] = -1.0, 1.0, 1.0
_SKEW[0, 5], _SKEW[1, 6], _SKEW[0, 7] = -1.0, -1.0, 1.0
_MINUS_I = -np.eye(3)


def _set_pose_columns(J: Array, w_base: Array) -> None:
    """Write the pose columns (omega, v) into the last 6 columns of J (n, 3, k + 6) for
    readings at ``w_base`` (n, 3) = R p_W, mm (``design.pose_columns``, in three numpy calls)."""
    n, _, p = J.shape
    J[:, :, p - 6 : p - 3] = (w_base @ _SKEW).reshape(n, 3, 3)
    J[:, :, p - 3 :] = _MINUS_I


def _cosine(g: Array, column_norms: Array, cost: float) -> float:
    """MINPACK's gradient test: the largest |J_j . r| / (|J_j| |r|), g = J^T r, cost = |r|^2 / 2."""
    rnorm = math.sqrt(2.0 * cost)
    return float(np.maximum.reduce(np.abs(g) / np.maximum(column_norms * rnorm, 1e-300)))


def _rotation(omega: Array) -> Array:
    """Rodrigues for one small rotation vector (the hot path; exp_so3 handles batches)."""
    x, y, z = omega.tolist()
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-16:
        a, b = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    else:
        theta = math.sqrt(theta2)
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta2
    # I + a K + b K^2 with K = [omega]_x, written out (K^2 = omega omega^T - theta^2 I).
    return np.array(
        [
            [1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y],
            [b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x],
            [b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)],
        ]
    )


def _retract(e: Array, R: Array, t: Array, delta: Array, k: int) -> tuple[Array, Array, Array]:
    return e + delta[:k], _rotation(delta[k : k + 3]) @ R, t + delta[k + 3 :]


def spd_solve(A: Array, b: Array) -> Array:
    """Solve A x = b for symmetric positive definite A (p, p), b (p,) or (p, m). Raises
    LinAlgError where A is not positive definite: its Cholesky factorisation is the test."""
    np.linalg.cholesky(A)
    return np.asarray(np.linalg.solve(A, b), dtype=float)


def _least_squares_step(Jr: Array, r: Array) -> Array:
    """Gauss-Newton step via the normal equations; minimum-norm where they are singular (a
    pose direction the readings cannot fix is left where it is)."""
    try:
        return -spd_solve(Jr.T @ Jr, Jr.T @ r)
    except np.linalg.LinAlgError:
        return np.asarray(-np.linalg.lstsq(Jr, r, rcond=None)[0], dtype=float)


def solve(
    tcp_mdh: Array,
    flat_mask: NDArray[np.bool_],
    q_rad: Array,
    p_W: Array,
    position_index: NDArray[np.int64],
    names: list[str],
    options: SolverOptions | None = None,
) -> SolveOutput:
    """Identify the selected MDH errors and ``T_base_W``.

    tcp_mdh : (N, 5) nominal TCP model; flat_mask : (5N,) errors to identify;
    q_rad : (n, N) joints, rad; p_W : (n, 3) ball centres in W, mm (Eq. 2);
    position_index : (n,) mounting of each reading; names : k + 6 unknown names.
    """
    opt = options or _DEFAULT_OPTIONS
    prob = _Problem(tcp_mdh, flat_mask, q_rad, p_W, position_index, opt.compliance)
    k = len(prob.cols)

    # Nominal evaluation: FK for the initial frame, Jacobian for rank, Eq. 9 and the first step.
    tcp0, Jfull0 = prob.full_jacobian(None)
    n_fk, n_jac = 1, 1
    if opt.initial_T_base_W is None:
        T0 = initial_frame(p_W, tcp0, opt.initial_frame)
    else:
        T0 = np.asarray(opt.initial_T_base_W, dtype=float)
    R, t = T0[:3, :3].copy(), T0[:3, 3].copy()
    e = np.zeros(k)
    if opt.noise is not None:
        J_q = prob.joint_jacobian(Jfull0)  # (n, 3, N)
        prob.W = opt.noise.whitening(position_index, J_q)
    w = p_W @ R.T  # readings in the base frame (without t), mm
    J = prob.jacobian(Jfull0, R, w=w)
    step_scale = physical_scale(flat_mask)
    if opt.compliance is not None:
        step_scale = np.insert(step_scale, len(prob.sel), opt.compliance.scale)
    # Identifiability from the design Jacobian: pose columns taken at the model TCP, as if the
    # readings fitted exactly. The symmetries between the W pose and the errors (a turn about
    # the base z axis, say) leave the cost unchanged but turn the residual with them, so the
    # Jacobian at a misfit start (~1 mm) shows them as merely weak (~1e-3), not as null.
    # If something cannot be identified, keep the pose and the default (minimal) errors first.
    priority, is_error = _priority(prob.mdh0, flat_mask, k)
    design = prob.jacobian(Jfull0, R, w_base=tcp0 - t, weighted=False)
    blind_axes_W = unobservable_rotation_axes(p_W)
    ident = analyse(design, names, step_scale, priority, droppable=is_error)
    P = ident.basis  # None when full rank

    def reduced(Jm: Array) -> Array:
        return Jm if P is None else Jm @ P

    def lift(z: Array) -> Array:
        return z if P is None else P @ z

    tcp = tcp0
    r = prob.weigh((tcp - (w + t)).ravel())
    if opt.linear_step:
        # Eq. 9, the linearised identification, here with the pose columns beside the errors:
        # holding W at its initial estimate would make the errors absorb that estimate's misfit,
        # which the iterations then have to undo.
        step = lift(_least_squares_step(reduced(J), r))
        e, R, t = _retract(e, R, t, step, k)
        # Re-linearise here, usually a few um from the solution: later steps then shrink
        # quadratically.
        tcp, Jfull0 = prob.full_jacobian(e)
        n_fk += 1
        n_jac += 1
        w = p_W @ R.T
        r = prob.weigh((tcp - (w + t)).ravel())
        J = prob.jacobian(Jfull0, R, w=w)

    # The normal matrix of the (reduced) Jacobian, kept while the Jacobian is frozen.
    Jr = reduced(J)
    A: Array | None = Jr.T @ Jr
    assert A is not None
    sd = np.sqrt(A.diagonal())  # column norms
    scale = sd.copy()
    scale[scale == 0] = 1.0
    cost = 0.5 * float(r @ r)
    lam = 1e-6

    def refresh(e: Array, R: Array) -> tuple[Array, float]:
        """Re-linearise at (e, R): the Jacobian, and the distance moved since (zero)."""
        nonlocal n_jac
        _, Jf = prob.full_jacobian(e)
        n_jac += 1
        return prob.jacobian(Jf, R), 0.0

    moved_mm = 0.0  # distance moved since the error Jacobian was evaluated, mm at the TCP
    success, message = False, "iteration limit reached"
    it = 0
    for it in range(1, opt.max_iterations + 1):  # noqa: B007 (reported after the loop)
        if A is None:  # re-linearised
            Jr = reduced(J)
            A = Jr.T @ Jr
            sd = np.sqrt(A.diagonal())
            np.maximum(scale, sd, out=scale)
        g = Jr.T @ r
        damped = A.copy()
        damped.reshape(-1)[:: A.shape[0] + 1] += lam * scale**2
        try:
            z = -spd_solve(damped, g)
        except np.linalg.LinAlgError:
            lam = max(lam * 10, 1e-6)
            continue
        delta = lift(z)
        step_mm = float(np.maximum.reduce(np.abs(delta) * step_scale))
        predicted = -float(g @ z) - 0.5 * float(z @ (A @ z))
        # A small step means convergence only near Gauss-Newton (heavy damping shrinks every
        # step) or where the gradient vanishes: MINPACK's cosine test, |J_j . r| / |J_j| |r|.
        stationary = lam <= _GAUSS_NEWTON_LAMBDA or _cosine(g, sd, cost) <= _GTOL
        negligible = stationary and (step_mm <= opt.step_tol_mm or predicted <= opt.ftol * cost)
        if negligible and moved_mm <= _JACOBIAN_REUSE_MM:
            # A step this small cannot change the fit: take it without another evaluation
            # (the TCP moves < step_tol_mm, so the last FK stands for it).
            e, R, t = _retract(e, R, t, delta, k)
            success, message = True, "converged: step below tolerance"
            break
        e_t, R_t, t_t = _retract(e, R, t, delta, k)
        tcp_t = prob.tcp(e_t)
        n_fk += 1
        r_t = prob.weigh(prob.raw_residual(tcp_t, R_t, t_t).ravel())
        cost_t = 0.5 * float(r_t @ r_t)
        actual = cost - cost_t
        rho = actual / predicted if predicted > 0 else (1.0 if actual >= 0 else -1.0)
        stale = moved_mm > _JACOBIAN_REUSE_MM
        if actual < 0:
            lam = max(lam * 4, 1e-9)
            if negligible:
                if not stale:
                    success, message = True, "converged: no further decrease possible"
                    break
                lam = 1e-6
                J, moved_mm = refresh(e, R)
                A = None
            continue
        e, R, t, r, cost, tcp = e_t, R_t, t_t, r_t, cost_t, tcp_t
        lam = max(lam * max(1 / 3, 1 - (2 * rho - 1) ** 3), 1e-12)
        moved_mm += step_mm
        if abs(rho - 1.0) > 0.25 or (negligible and moved_mm > _JACOBIAN_REUSE_MM):
            # The linear model predicted the decrease poorly, or we are converging far from
            # where the Jacobian was taken: re-linearise (it is frozen otherwise).
            J, moved_mm = refresh(e, R)
            A = None
    raw = prob.raw_residual(tcp, R, t)
    if prob.small is not None:  # its buffers serve the next identification of this shape
        release(prob.small)
    return SolveOutput(
        errors=e,
        R_base_W=R,
        t_base_W_mm=t,
        residual_mm=raw,
        J=J,
        r=prob.weigh(raw.ravel()),
        identifiability=ident,
        normal=A,
        iterations=it,
        n_fk=n_fk,
        n_jacobian=n_jac,
        blind_axes_W=blind_axes_W,
        success=success,
        message=message,
        T_initial=T0,
    )
