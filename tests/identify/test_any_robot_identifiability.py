"""Identifiability from the structure: the error set found from each
preset's identification Jacobian (rank, dependent columns named) is the calibration's default
set; a noise-free simulated calibration of every preset recovers the true TCP model."""

from __future__ import annotations

import numpy as np
import pytest

from multical.cli.plan import default_fixture
from multical.identify.calibrate import calibrate
from multical.identify.identifiability import structural_error_set
from multical.identify.parameters import default_error_mask
from multical.kinematics.mdh import fk_tcp
from multical.robots.presets import PRESETS, preset
from multical.robots.rod import Rod
from multical.simulate.session import SimulationNoise, simulate_session, simulate_validation
from multical.validation import accuracy

ROD = Rod(125, 500, 90)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_structural_set_is_the_default_set(name: str) -> None:
    robot = preset(name)
    tcp = ROD.tcp_mdh(robot.mdh)
    es = structural_error_set(tcp, robot.joint_limits_rad)
    np.testing.assert_array_equal(es.mask, default_error_mask(tcp))
    assert int(es.mask.sum()) == 21
    # theta1 and d1 move with the device pose; every left-out error says what it equals
    assert {"dtheta1", "dd1"} <= set(es.left_out)
    assert all(es.left_out.values())


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_noise_free_calibration_recovers_the_truth(name: str) -> None:
    robot = preset(name)
    session, truth = simulate_session(
        robot, ROD, T_base_W=default_fixture(robot), noise=SimulationNoise(0.0), seed=2
    )
    result = calibrate(session)
    q, p = simulate_validation(truth, robot, 100, noise_mm=0.0, seed=3)
    # registered rigidly, as the paper's validation: theta1 and d1 are not identified (they
    # move with the device pose), so the model may differ from the truth by a turn about axis 1
    acc = accuracy(fk_tcp(result.tcp_mdh, q), p)
    assert acc.max_mm < 1e-6, (name, acc)
