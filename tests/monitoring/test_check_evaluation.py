"""Check evaluation on simulated cells: drift versus a moved device versus noise."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from multical.kinematics.mdh import fk_tcp
from multical.measurement.errors import InputError
from multical.monitoring import CheckReadings, evaluate_check, noise_floors

THRESHOLDS: dict[str, Any] = {"device_threshold_mm": 0.02, "robot_threshold_mm": 0.02}
THETA2_DRIFT_RAD = np.deg2rad(0.05)


def _true_change_W(cell, errors_after):
    """(k, 3) true motion of the ball in W from the baseline errors to errors_after, mm."""
    R_W_base = cell.model.T_base_W[:3, :3].T
    nominal = cell.model.tcp_mdh - cell.errors
    dp = fk_tcp(nominal + errors_after, cell.q_rad) - fk_tcp(cell.model.tcp_mdh, cell.q_rad)
    return dp @ R_W_base.T


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_theta2_drift_is_robot_drift_of_the_right_size(cell_factory, seed):
    cell = cell_factory(seed=seed)
    drifted = cell.errors.copy()
    drifted[1, 0] += THETA2_DRIFT_RAD
    ev = evaluate_check(cell.baseline, cell.check(drifted), model=cell.model, **THRESHOLDS)
    assert ev.cause == "robot_drift"
    true = np.linalg.norm(_true_change_W(cell, drifted), axis=1)
    true_rms = float(np.sqrt(np.mean(true**2)))
    assert 0.1 < true_rms < 2.0  # 0.05 deg at the arm's ~0.5-1 m levers
    assert ev.robot_drift_mm == pytest.approx(true_rms, rel=0.05)
    np.testing.assert_allclose(ev.tcp_error_mm, true, atol=0.02)
    assert ev.device_offset_mm < 0.01  # the robot's mean shift is not blamed on the device
    assert ev.drift_estimate["theta2"] == pytest.approx(THETA2_DRIFT_RAD, rel=0.05)


def test_without_the_model_the_robots_mean_shift_is_blamed_on_the_device(cell_factory):
    cell = cell_factory(seed=1)  # targets whose deviations share a large mean under theta2 drift
    drifted = cell.errors.copy()
    drifted[1, 0] += THETA2_DRIFT_RAD
    now = cell.check(drifted)
    ev = evaluate_check(cell.baseline, now, model=cell.model, **THRESHOLDS)
    bare = evaluate_check(cell.baseline, now, **THRESHOLDS)
    assert np.linalg.norm(ev.mean_deviation_mm) > 0.1
    assert ev.cause == "robot_drift"
    assert bare.cause == "both"
    assert bare.device_offset_mm == pytest.approx(np.linalg.norm(ev.mean_deviation_mm))
    assert bare.remainder_rms_mm == pytest.approx(ev.remainder_rms_mm, rel=1e-9)


def test_drift_outside_the_fitted_set_still_counts_as_robot(cell):
    drifted = cell.errors.copy()
    drifted[2, 3] += np.deg2rad(0.05)  # alpha3: not among the default drift parameters
    ev = evaluate_check(cell.baseline, cell.check(drifted), model=cell.model, **THRESHOLDS)
    assert ev.robot_drift
    assert ev.remainder_rms_mm > 0.1


def test_pure_translation_of_the_device_is_device_moved(cell):
    offset = np.array([0.2, -0.1, 0.15])
    now = cell.check(seed=7)
    bumped = CheckReadings.of(now.joints_deg, now.displacement_mm + offset, "readings")
    ev = evaluate_check(cell.baseline, bumped, model=cell.model, **THRESHOLDS)
    assert ev.cause == "device_moved"
    np.testing.assert_allclose(ev.device_translation_mm, offset, atol=0.01)
    assert ev.robot_drift_mm < 0.015
    assert not ev.robot_drift


def test_bump_and_drift_together_are_both(cell):
    drifted = cell.errors.copy()
    drifted[1, 0] += THETA2_DRIFT_RAD
    now = cell.check(drifted, seed=8)
    offset = np.array([0.0, 0.3, 0.0])
    both = CheckReadings.of(now.joints_deg, now.displacement_mm + offset, "readings")
    ev = evaluate_check(cell.baseline, both, model=cell.model, **THRESHOLDS)
    assert ev.cause == "both"
    np.testing.assert_allclose(ev.device_translation_mm, offset, atol=0.01)


def test_sensor_noise_alone_raises_no_alarm_over_many_seeds(cell):
    # 300 simulated checks of an unchanged robot with 3 um sensors: no cause at 20 um.
    causes = [
        evaluate_check(cell.baseline, cell.check(seed=s), model=cell.model, **THRESHOLDS).cause
        for s in range(100, 400)
    ]
    assert causes.count("ok") == 300


def test_noise_floors_hold_their_false_alarm_rate(cell):
    # Thresholds at zero: only the chi-square tests stand between noise and a cause. Pure
    # noise on both readings must exceed each at close to the stated rate.
    rng = np.random.default_rng(3)
    rate, n = 0.02, 3000
    device = robot = 0
    for _ in range(n):
        noisy = CheckReadings.of(
            cell.baseline.joints_deg,
            cell.baseline.displacement_mm + rng.normal(0, 0.003 * np.sqrt(2), (8, 3)),
            "readings",
        )
        ev = evaluate_check(
            cell.baseline,
            noisy,
            model=cell.model,
            device_threshold_mm=0.0,
            robot_threshold_mm=0.0,
            false_alarm_rate=rate,
        )
        device += ev.device_moved
        robot += ev.robot_drift
    sd = np.sqrt(rate * (1 - rate) / n)  # binomial: 0.0026
    assert abs(device / n - rate) < 4 * sd
    assert abs(robot / n - rate) < 4 * sd


def test_noise_floor_formula():
    device, robot = noise_floors(8, 0.003, 1e-3)
    # |c| per axis sd 3 um * sqrt(2/8) = 1.5 um; chi2_3(0.999) = 16.27 -> 6.05 um
    assert device == pytest.approx(0.0015 * np.sqrt(16.266), rel=1e-3)
    assert robot == pytest.approx(np.sqrt(2 * 0.003**2 / 8 * 46.797), rel=1e-3)


def test_joints_reached_differently_are_corrected_by_the_model(cell):
    rng = np.random.default_rng(5)
    q_now = cell.q_rad + np.deg2rad(rng.normal(0, 0.02, cell.q_rad.shape))
    # the unchanged robot reaching slightly different joints: its readings move with them
    R_W_base = cell.model.T_base_W[:3, :3].T
    moved = (fk_tcp(cell.model.tcp_mdh, q_now) - fk_tcp(cell.model.tcp_mdh, cell.q_rad)) @ (
        R_W_base.T
    )
    now = CheckReadings.of(np.rad2deg(q_now), cell.baseline.displacement_mm + moved, "readings")
    assert evaluate_check(cell.baseline, now, model=cell.model, **THRESHOLDS).cause == "ok"
    assert evaluate_check(cell.baseline, now, **THRESHOLDS).cause != "ok"


def test_spread_is_the_scatter_of_the_ball_centres(cell):
    ev = evaluate_check(cell.baseline, cell.check(), **THRESHOLDS)
    d = cell.baseline.displacement_mm
    assert ev.baseline_spread_mm == pytest.approx(
        np.sqrt(np.mean(np.sum((d - d.mean(0)) ** 2, axis=1)))
    )
    assert ev.baseline_spread_mm > 0.5  # uncompensated random errors: mm-level scatter


def test_errors_name_the_argument(cell):
    short = CheckReadings.of(cell.baseline.joints_deg[:5], cell.baseline.displacement_mm[:5], "r")
    with pytest.raises(InputError, match="readings: has 5 targets but the baseline has 8"):
        evaluate_check(cell.baseline, short, **THRESHOLDS)
    with pytest.raises(InputError, match="displacement_mm"):
        CheckReadings.of(cell.baseline.joints_deg, np.zeros((8, 2)), "readings")
    with pytest.raises(InputError, match="robot_threshold_mm"):
        evaluate_check(cell.baseline, cell.baseline, device_threshold_mm=0.1, robot_threshold_mm=-1)


def test_evaluation_serialises_to_plain_json(cell):
    ev = evaluate_check(cell.baseline, cell.check(), model=cell.model, **THRESHOLDS)
    doc = json.loads(json.dumps(ev.as_dict()))
    assert doc["cause"] == "ok"
    assert len(doc["deviation_mm"]) == 8 and set(doc["drift_estimate"]) >= {"theta2", "d4"}
