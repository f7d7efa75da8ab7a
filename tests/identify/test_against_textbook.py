"""Our identification against a textbook scipy.optimize.least_squares solution of Eq. 10,
over robots, rods, fixture placements and configuration counts: the validation error must be
no worse on any case (they should reach the same optimum)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

import multical
from multical.identify.parameters import default_error_mask
from multical.kinematics.mdh import fk_tcp
from multical.kinematics.transforms import from_rpy_rad, kabsch, make_T
from multical.robots import Robot, Rod, staubli_tx90
from multical.simulate import SimulationNoise, simulate_session, simulate_validation
from multical.validation import accuracy


def ur5_like() -> Robot:
    """A UR5-like arm in standard DH (beta = 0): axes 2, 3 and 4 are parallel."""
    rows = [
        {"theta_deg": 0, "d_mm": 89.2, "a_mm": 0, "alpha_deg": 90},
        {"theta_deg": 0, "d_mm": 0, "a_mm": -425.0, "alpha_deg": 0},
        {"theta_deg": 0, "d_mm": 0, "a_mm": -392.25, "alpha_deg": 0},
        {"theta_deg": 0, "d_mm": 109.15, "a_mm": 0, "alpha_deg": 90},
        {"theta_deg": 0, "d_mm": 94.65, "a_mm": 0, "alpha_deg": -90},
        {"theta_deg": 0, "d_mm": 82.3, "a_mm": 0, "alpha_deg": 0},
    ]
    return Robot.from_rows("ur5_like", rows, np.array([[-360.0, 360.0]] * 6))


def textbook(session: multical.Session) -> np.ndarray:
    """Eq. 10 by least_squares with a numeric Jacobian; returns the calibrated TCP table."""
    m0 = session.tcp_mdh
    mask = default_error_mask(m0)
    q, p_W = session.joints_rad, session.p_W_mm

    def residual(x: np.ndarray) -> np.ndarray:
        m = m0.copy()
        m[mask] += x[:-6]
        R = Rotation.from_rotvec(x[-6:-3]).as_matrix()
        return (p_W @ R.T + x[-3:] - fk_tcp(m, q)).ravel()

    T = kabsch(p_W, fk_tcp(m0, q))
    x0 = np.concatenate(
        [np.zeros(mask.sum()), Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3]]
    )
    sol = least_squares(residual, x0, jac="2-point", ftol=1e-14, xtol=1e-14, gtol=1e-14)
    m = m0.copy()
    m[mask] += sol.x[:-6]
    return m


CASES: dict[str, dict[str, Any]] = {
    "tx90-125-500-90-n30": dict(rod=Rod(125, 500, 90), per_position=6),
    "tx90-425-650-90-n40": dict(rod=Rod(425, 650, 90), per_position=8),
    "tx90-100-100-135-n20": dict(rod=Rod(100, 100, 135), per_position=4),
    "tx90-250-300-135-n12": dict(rod=Rod(250, 300, 135), per_position=3, seed=5),
    "tx90-moved-fixture": dict(
        rod=Rod(200, 200, 135),
        per_position=5,
        T_base_W=make_T(from_rpy_rad(np.deg2rad([0.5, 0.3, -35.0])), [350.0, 150.0, -150.0]),
    ),
    "ur5-125-300-90-n25": dict(
        robot=ur5_like(),
        rod=Rod(125, 300, 90),
        per_position=5,
        T_base_W=make_T(np.eye(3), [300.0, -200.0, -200.0]),
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_no_worse_than_textbook_least_squares(case):
    kw = dict(CASES[case])
    kw.setdefault("seed", 1)
    noise = SimulationNoise(sensor_mm=0.003, encoder_rad=float(np.deg2rad(0.001)), datum_mm=0.017)
    session, truth = simulate_session(noise=noise, **kw)
    robot = kw.get("robot", staubli_tx90())
    q, measured = simulate_validation(truth, robot, 100, seed=7)
    ours = multical.calibrate(session)
    ref_mdh = textbook(session)
    ours_acc = accuracy(fk_tcp(ours.tcp_mdh, q), measured)
    ref_acc = accuracy(fk_tcp(ref_mdh, q), measured)
    nominal_acc = accuracy(fk_tcp(session.tcp_mdh, q), measured)
    assert ours.success, ours.message
    assert ours_acc.mean_mm <= ref_acc.mean_mm + 1e-6, (ours_acc, ref_acc)
    assert ours_acc.max_mm <= ref_acc.max_mm + 1e-6, (ours_acc, ref_acc)
    assert ours_acc.mean_mm < nominal_acc.mean_mm / 3
    # The same optimum: predictions agree to far below the measurement noise.
    np.testing.assert_allclose(fk_tcp(ours.tcp_mdh, q), fk_tcp(ref_mdh, q), atol=1e-5)
