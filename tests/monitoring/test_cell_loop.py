"""The check loop on one simulated robot: calibrate, choose targets, take the baseline, drift."""

from __future__ import annotations

import numpy as np

from multical.identify import calibrate
from multical.kinematics.transforms import apply_T
from multical.monitoring import (
    AlarmState,
    CheckModel,
    CheckReadings,
    evaluate_check,
    select_check_targets,
    update_alarm,
)
from multical.robots.presets import staubli_tx90
from multical.robots.rod import Rod
from multical.simulate import PAPER_FIXTURE_W_MM, random_errors, reach_datum, simulate_session


def test_growing_theta2_drift_warns_then_alarms_and_a_bump_does_not():
    robot, rod = staubli_tx90(), Rod(125.0, 500.0, 90.0)
    e = random_errors(robot, rod, np.random.default_rng(21))
    session, truth = simulate_session(robot, rod, errors=e, per_position=8, seed=22)
    model = CheckModel.from_result(calibrate(session))
    home_base = apply_T(model.T_base_W, PAPER_FIXTURE_W_MM[0])
    pool = reach_datum(robot, model.tcp_mdh, home_base, 40, np.random.default_rng(23))
    targets = select_check_targets(model, np.rad2deg(pool), 8)
    q = np.deg2rad(targets.joints_deg)

    def measure(errors, seed, offset_W_mm=(0.0, 0.0, 0.0)):
        s, _ = simulate_session(
            robot,
            rod,
            errors=errors,
            configurations_rad=q,
            position_index=np.zeros(len(q), dtype=np.int64),
            fixture_W_mm=PAPER_FIXTURE_W_MM[:1],
            T_base_W=truth.T_base_W,
            seed=seed,
        )
        return CheckReadings.of(np.rad2deg(s.joints_rad), s.displacement_mm + offset_W_mm, "r")

    baseline = measure(e, 0)
    home = PAPER_FIXTURE_W_MM[0]
    unchanged = evaluate_check(
        baseline,
        measure(e, 50),
        model=model,
        home_W_mm=home,
        device_threshold_mm=0.05,
        robot_threshold_mm=0.02,
    )
    assert unchanged.cause == "ok"
    assert unchanged.model_error_mm is not None
    assert unchanged.model_error_mm.max() < 0.02  # the calibration's residual at the home datum
    # theta2 drifts by 0.002 deg per check; warning at 0.05 mm, alarm at 0.10 mm (robot part)
    robot_state, levels = AlarmState(), []
    for n in range(1, 13):
        drifted = e.copy()
        drifted[1, 0] += np.deg2rad(0.002 * n)
        ev = evaluate_check(
            baseline,
            measure(drifted, n),
            model=model,
            home_W_mm=home,
            device_threshold_mm=0.05,
            robot_threshold_mm=0.02,
        )
        assert not ev.device_moved
        if n == 12:  # 0.024 deg: the model's absolute error now carries the drift
            assert ev.model_error_mm is not None
            np.testing.assert_allclose(ev.model_error_mm, ev.tcp_error_mm, atol=0.02)
        robot_state = update_alarm(robot_state, ev.robot_drift_mm, 0.05, 0.10, 0.01)
        levels.append(robot_state.level)
    # Measured: ~0.0079 mm of robot deviation per 0.001 deg over these targets, so the warning
    # is due at check 4 (0.008 deg, 0.063 mm) and the alarm at check 7 (0.014 deg, 0.110 mm).
    first_warning, first_alarm = levels.index("warning") + 1, levels.index("alarm") + 1
    assert abs(first_warning - 4) <= 1 and abs(first_alarm - 7) <= 1
    assert levels[: first_warning - 1] == ["ok"] * (first_warning - 1)
    assert levels[first_alarm:] == ["alarm"] * (12 - first_alarm)
    # a bumped device on the unchanged robot: device moved, robot unchanged
    ev = evaluate_check(
        baseline,
        measure(e, 99, (0.0, 0.08, -0.05)),
        model=model,
        device_threshold_mm=0.05,
        robot_threshold_mm=0.02,
    )
    assert ev.cause == "device_moved"
    assert ev.robot_drift_mm < 0.02
