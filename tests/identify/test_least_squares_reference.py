"""Our identification against ``scipy.optimize.least_squares`` with our analytic Jacobian: the
independent reference for the solver (its Levenberg-Marquardt, its frozen Jacobians, its
stopping rules), on simulated sessions whose truth is known.

The reference solves Eq. 10 over x = (the default MDH errors e, a rotation vector omega,
t_base_W), ``T_base_W = (Exp(omega) R0, t)`` about the Kabsch start R0, residual
``f(q, m0 + e) - T_base_W p_W`` (mm). Its Jacobian: the TCP's by the MDH parameters from
:func:`multical.kinematics.mdh.tcp_jacobian`, and by the pose ``[R p_W]_x J_l(omega)`` (SO(3)'s
left Jacobian) and ``-I``. Its residual is the convention's textbook FK (five elementary
transforms per link) in long double: least_squares accepts a step by the cost it computes, and
in double precision that cost is only resolved to ~1e-14 mm^2 (residuals of a few um between
coordinates of ~1000 mm), which leaves its weakest parameter direction loose by up to ~2e-8;
in long double (64-bit mantissa on x86-64) the optimum it stops at is the exact one.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

import multical
from multical.identify.parameters import default_error_mask
from multical.kinematics.mdh import fk_tcp, tcp_jacobian
from multical.kinematics.transforms import exp_so3, kabsch, skew
from multical.robots import preset
from multical.simulate import SimulationNoise, simulate_session, workspace_configurations

PARAMETER_TOL = 1e-9
"""mm, rad: the two solutions' errors and device pose."""


def left_jacobian(omega: np.ndarray) -> np.ndarray:
    """SO(3)'s left Jacobian: d Exp(omega + d) = Exp(J_l(omega) d) Exp(omega) to first order."""
    theta = float(np.linalg.norm(omega))
    K = skew(omega)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * K
    return (
        np.eye(3)
        + (1.0 - np.cos(theta)) / theta**2 * K
        + (theta - np.sin(theta)) / theta**3 * (K @ K)
    )


def textbook_tcp(mdh: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(n, 3) TCP by ``Rz(theta + q) Tz(d) Tx(a) Rx(alpha) Ry(beta)`` per link, long double."""

    def rot(axis: int, angle: np.ndarray) -> np.ndarray:
        c, s = np.cos(angle), np.sin(angle)
        i, j = [a for a in range(3) if a != axis]
        sign = -1.0 if axis == 1 else 1.0
        T = np.zeros((*angle.shape, 4, 4), dtype=np.longdouble)
        T[..., axis, axis] = T[..., 3, 3] = 1.0
        T[..., i, i], T[..., j, j] = c, c
        T[..., i, j], T[..., j, i] = -sign * s, sign * s
        return T

    def move(axis: int, length: np.longdouble) -> np.ndarray:
        T = np.eye(4, dtype=np.longdouble)
        T[axis, 3] = length
        return T

    m = np.asarray(mdh, dtype=np.longdouble)
    qq = np.asarray(q, dtype=np.longdouble)
    T = np.broadcast_to(np.eye(4, dtype=np.longdouble), (len(qq), 4, 4))
    for i, (theta, d, a, alpha, beta) in enumerate(m):
        T = T @ rot(2, theta + qq[:, i]) @ move(2, d) @ move(0, a)
        T = T @ rot(0, np.full(len(qq), alpha)) @ rot(1, np.full(len(qq), beta))
    return T[:, :3, 3]


def exp_so3_long(omega: np.ndarray) -> np.ndarray:
    """Rodrigues' rotation of one rotation vector, long double."""
    w = np.asarray(omega, dtype=np.longdouble)
    theta = np.sqrt(w @ w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]], dtype=np.longdouble)
    if theta < 1e-12:
        return np.eye(3, dtype=np.longdouble) + K
    return np.eye(3) + np.sin(theta) / theta * K + (1 - np.cos(theta)) / theta**2 * (K @ K)


def reference(session: multical.Session) -> tuple[np.ndarray, np.ndarray]:
    """Errors (k,) and T_base_W (4, 4) by least_squares with the analytic Jacobian."""
    m0, q, p_W = session.tcp_mdh, session.joints_rad, session.p_W_mm
    sel = np.flatnonzero(default_error_mask(m0).ravel())
    k, n = len(sel), len(q)
    T0 = kabsch(p_W, fk_tcp(m0, q))
    R0 = T0[:3, :3]

    def model(x: np.ndarray) -> np.ndarray:
        m = m0.ravel().astype(np.longdouble)
        m[sel] += x[:k]
        return m.reshape(m0.shape)

    p_W_long, R0_long = p_W.astype(np.longdouble), R0.astype(np.longdouble)

    def residual(x: np.ndarray) -> np.ndarray:
        R = exp_so3_long(x[k : k + 3]) @ R0_long
        t = x[k + 3 :].astype(np.longdouble)
        r = textbook_tcp(model(x), q) - (p_W_long @ R.T + t)
        return np.asarray(r.ravel(), dtype=float)

    def jacobian(x: np.ndarray) -> np.ndarray:
        R = exp_so3(x[k : k + 3]) @ R0
        _, J_mdh = tcp_jacobian(np.asarray(model(x), dtype=float), q)  # (n, 3, 5N)
        J = np.empty((n, 3, k + 6))
        J[:, :, :k] = J_mdh[:, :, sel]
        J[:, :, k : k + 3] = skew(p_W @ R.T) @ left_jacobian(x[k : k + 3])
        J[:, :, k + 3 :] = -np.eye(3)
        return J.reshape(3 * n, k + 6)

    x0 = np.concatenate([np.zeros(k + 3), T0[:3, 3]])
    eps = float(np.finfo(float).eps)
    sol = least_squares(residual, x0, jac=jacobian, method="lm", ftol=eps, xtol=eps, gtol=eps)
    assert sol.success, sol.message
    T = np.eye(4)
    T[:3, :3] = exp_so3(sol.x[k : k + 3]) @ R0
    T[:3, 3] = sol.x[k + 3 :]
    return sol.x[:k], T


@pytest.mark.parametrize(
    ("model", "seed"), [("staubli_tx90", 0), ("staubli_tx90", 1), ("kr16", 2), ("ur5e", 3)]
)
def test_our_identification_is_least_squares_with_the_analytic_jacobian(model, seed):
    session, truth = simulate_session(
        preset(model), per_position=8, seed=seed, noise=SimulationNoise(sensor_mm=0.003)
    )
    ours = multical.calibrate(session)
    errors, T_base_W = reference(session)
    k = len(errors)
    assert ours.success, ours.message
    np.testing.assert_allclose(ours.x[:k], errors, rtol=0, atol=PARAMETER_TOL)
    np.testing.assert_allclose(ours.T_base_W, T_base_W, rtol=0, atol=PARAMETER_TOL)
    # and both found the truth, to within what 3 um sensor noise allows
    q = workspace_configurations(session.robot, 100, np.random.default_rng(7))
    assert np.abs(fk_tcp(ours.tcp_mdh, q) - fk_tcp(truth.tcp_mdh, q)).max() < 0.05
    np.testing.assert_allclose(ours.T_base_W[:3, 3], truth.T_base_W[:3, 3], rtol=0, atol=0.05)
