"""Mixed sessions: device readings and tracker points of one robot identified together
(multical.identify.mixed), their document, and ``multical calibrate`` on one."""

from __future__ import annotations

import copy
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from multical.identify import mixed as M
from multical.identify.calibrate import calibrate
from multical.identify.mixed import (
    MIXED_RESULT_FORMAT,
    TRACKER_SIGMA_MM,
    MixedResult,
    calibrate_mixed,
)
from multical.identify.noise import NoiseModel
from multical.identify.parameters import default_error_mask, error_names
from multical.identify.tracker import calibrate_tracker, target_in_base_mm
from multical.kinematics.mdh import chain
from multical.kinematics.transforms import inv_T
from multical.measurement.errors import SessionError
from multical.measurement.session import MixedSession, load_measurements
from multical.measurement.tracker import TrackerSession
from multical.simulate.session import (
    PAPER_FIXTURE_W_MM,
    SimulationNoise,
    Truth,
    simulate_session,
)
from tests.identify.test_tracker import R_N_PROBE, T_I_BASE, TARGET_MM

NAMES = error_names(6)


def _mixed(
    per_position: int,
    n_positions: int,
    n_points: int,
    sensor_mm: float = 0.0,
    tracker_mm: float = 0.0,
    sigma: bool = False,
    seed: int = 3,
    poses: bool = False,
) -> tuple[MixedSession, Truth]:
    """A TX90 with the simulator's errors: device readings at the paper's first
    ``n_positions`` mountings and ``n_points`` tracker points of TARGET_MM, measured in the
    instrument frame T_I_BASE (``poses``: with the probe's orientation R_N_PROBE)."""
    noise = SimulationNoise(sensor_mm=sensor_mm)
    fixture = PAPER_FIXTURE_W_MM[:n_positions]
    device, truth = simulate_session(
        per_position=per_position, fixture_W_mm=fixture, noise=noise, seed=seed
    )
    robot = device.robot
    rng = np.random.default_rng(seed + 100)
    lim = robot.joint_limits_rad
    q = rng.uniform(0.8 * lim[:, 0], 0.8 * lim[:, 1], (n_points, 6))
    f = target_in_base_mm(truth.flange_mdh, TARGET_MM, q)
    m = f @ T_I_BASE[:3, :3].T + T_I_BASE[:3, 3] + rng.normal(0, tracker_mm, f.shape)
    s = np.full((n_points, 3), tracker_mm) if sigma else None
    R = None
    if poses:
        RN = np.transpose(chain(truth.flange_mdh, q).frames[6, :, :, :3], (1, 0, 2))
        R = np.einsum("ab,nbc,cd->nad", T_I_BASE[:3, :3], RN, R_N_PROBE)
    tracker = TrackerSession(robot, q, m, s, np.array([0.0, 0.0, 100.0]), R_I_probe=R)
    return MixedSession(device, tracker), truth


def _assert_truth(res: MixedResult, truth: Truth, tol: float) -> None:
    e = truth.errors.ravel()
    assert max(abs(v - e[NAMES.index(n)]) for n, v in res.errors.items()) < tol
    assert np.abs(res.T_base_W - truth.T_base_W).max() < tol
    assert np.abs(res.T_base_I - inv_T(T_I_BASE)).max() < tol
    assert np.abs(res.target_frameN_mm - TARGET_MM).max() < tol


def test_noise_free_mixed_session_recovers_the_truth_to_1e_6():
    session, truth = _mixed(per_position=4, n_positions=5, n_points=15)
    res = calibrate_mixed(session)
    assert res.success and res.warnings == []
    # the device's default set: W and I both take up theta1 / d1, the target link 6's tilts
    default = [n for n, d in zip(NAMES, default_error_mask(session.device.tcp_mdh).ravel(),
                                 strict=True) if d]  # fmt: skip
    assert list(res.errors) == default
    assert res.rank == len(default) + 6 + 9  # errors, W, target, instrument frame
    assert "W_rz" in res.left_out["dtheta1"] and "I_rz" in res.left_out["dtheta1"]
    _assert_truth(res, truth, 1e-6)
    stats = res.residual_stats()
    assert stats["device"]["max_mm"] < 1e-6 and stats["tracker"]["max_mm"] < 1e-6


def test_noise_free_mixed_session_with_poses_recovers_the_probe_orientation():
    session, truth = _mixed(per_position=3, n_positions=5, n_points=10, poses=True)
    res = calibrate_mixed(session)
    assert res.success and {"tool_rx", "tool_ry", "tool_rz"} <= set(res.identified)
    _assert_truth(res, truth, 1e-6)
    assert res.R_frameN_probe is not None
    assert np.abs(res.R_frameN_probe - R_N_PROBE).max() < 1e-6


@pytest.mark.parametrize("poses", [False, True])
def test_the_stacked_jacobian_is_the_residuals_derivative(poses: bool):
    """Each column against central differences of the residual along the retraction."""
    session, _ = _mixed(per_position=2, n_positions=3, n_points=4, poses=poses)
    model = M._Mixed(session, np.arange(30), NoiseModel())
    try:
        s = model.retract(M._start(model, session), np.full(model.n_unknowns, 1e-4))
        _, _, Jd, Jt = model.evaluate(s)
        J = np.vstack([Jd, Jt.reshape(-1, model.n_unknowns)])
        h = 1e-6 / model.scale  # 1 nm at the TCP per column

        def residual(dx: np.ndarray) -> np.ndarray:
            rd, rt, _, _ = model.evaluate(model.retract(s, dx))
            return np.concatenate([rd, rt.ravel()])

        for j in range(model.n_unknowns):
            dx = np.zeros(model.n_unknowns)
            dx[j] = h[j]
            fd = (residual(dx) - residual(-dx)) / (2 * h[j])
            assert np.abs(fd - J[:, j]).max() < 1e-5 * max(np.abs(J[:, j]).max(), 1.0), j
    finally:
        model.close()


def test_a_mix_identifies_what_neither_part_does_alone():
    """Two readings at each of three mountings (18 equations for the device part's 27
    unknowns) and eight tracker points (24 equations for the tracker part's 27): neither part
    alone is full rank, the mix (42 equations, 36 unknowns) is, and recovers the truth."""
    session, truth = _mixed(per_position=2, n_positions=3, n_points=8)
    device = calibrate(session.device, parameters="all")
    assert device.rank == 18  # of 30 errors + 6 pose unknowns
    tracker = calibrate_tracker(session.tracker)
    assert tracker.rank == 24 and len(tracker.errors) == 15  # of 18 errors + 9
    res = calibrate_mixed(session)
    assert res.identifiability.rank == res.rank == 36 and len(res.errors) == 21
    _assert_truth(res, truth, 1e-6)


def test_each_part_is_whitened_by_its_own_noise():
    """3 um device sensors and 25 um tracker points: weighed by their own sigmas the
    chi-square is that of the degrees of freedom; the default tracker sigma is
    TRACKER_SIGMA_MM, so the same points without sigma_mm weigh alike."""
    session, truth = _mixed(6, 5, 20, sensor_mm=0.003, tracker_mm=TRACKER_SIGMA_MM, sigma=True)
    res = calibrate_mixed(session, noise=NoiseModel(sensor_mm=0.003))
    assert res.tracker_sigma_mm is None
    assert 0.6 < res.chi_square / res.dof < 1.4, res.chi_square / res.dof
    bare = replace_sigma(session)
    again = calibrate_mixed(bare, noise=NoiseModel(sensor_mm=0.003))
    assert again.tracker_sigma_mm == TRACKER_SIGMA_MM
    assert again.chi_square == pytest.approx(res.chi_square, rel=1e-6)
    _assert_truth(res, truth, 0.05)
    # a device sigma ten times too large weighs the device rows 100 times less
    loose = calibrate_mixed(session, noise=NoiseModel(sensor_mm=0.03))
    assert loose.chi_square < 0.5 * res.chi_square


def replace_sigma(session: MixedSession) -> MixedSession:
    """The session with its tracker points' sigma_mm dropped."""
    return MixedSession(session.device, replace(session.tracker, sigma_I_mm=None))


def test_the_mixed_document_round_trips_and_names_a_bad_field():
    session, _ = _mixed(per_position=2, n_positions=3, n_points=8)
    doc = json.loads(json.dumps(session.to_dict()))
    assert doc["format"] == "multical.session/2" and "measurements" in doc and "tracker" in doc
    again = load_measurements(doc)
    assert isinstance(again, MixedSession)
    np.testing.assert_allclose(again.device.p_W_mm, session.device.p_W_mm, atol=1e-9)
    np.testing.assert_allclose(again.device.joints_rad, session.device.joints_rad, atol=1e-9)
    np.testing.assert_allclose(again.tracker.points_I_mm, session.tracker.points_I_mm, atol=1e-9)
    np.testing.assert_allclose(
        again.tracker.target_frameN_mm, session.tracker.target_frameN_mm, atol=1e-9
    )
    np.testing.assert_allclose(again.robot.mdh, session.robot.mdh)
    bad = copy.deepcopy(doc)
    bad["tracker"]["points"][1]["position_mm"] = [1.0, 2.0]
    with pytest.raises(SessionError) as err:
        load_measurements(bad)
    assert err.value.field == "tracker.points[1].position_mm"
    bad = copy.deepcopy(doc)
    bad["measurements"][2]["position"] = 9
    with pytest.raises(SessionError) as err:
        load_measurements(bad)
    assert err.value.field == "measurements[2].position"
    bad = copy.deepcopy(doc)
    bad["measurements"] = []
    with pytest.raises(SessionError) as err:
        load_measurements(bad)
    assert err.value.field == "measurements" and "has 0 readings" in err.value.reason


def test_multical_calibrate_on_a_mixed_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    from multical.cli.main import main

    session, truth = _mixed(per_position=2, n_positions=3, n_points=8)
    path, out = tmp_path / "mixed.json", tmp_path / "result.json"
    session.save(path)
    assert main(["calibrate", str(path), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "device readings: 6, tracker points: 8; identified 36 of 45 unknowns" in printed
    assert "held at nominal: dtheta1" in printed
    assert "device residual (base frame): rms 0.0000 mm" in printed
    assert "tracker residual (instrument frame): rms 0.0000 mm" in printed
    doc = json.loads(out.read_text())
    assert doc["format"] == MIXED_RESULT_FORMAT
    values = {p["name"]: np.deg2rad(p["value"]) if p["unit"] == "deg" else p["value"]
              for p in doc["parameters"] if "value" in p}  # fmt: skip
    e = truth.errors.ravel()
    assert max(abs(v - e[NAMES.index(n)]) for n, v in values.items()) < 1e-6
    np.testing.assert_allclose(doc["T_base_W"], truth.T_base_W, atol=1e-6)
    assert main(["calibrate", str(path), "--robust", "huber"]) == 2
    # compensation refuses a mixed result and says why
    targets = tmp_path / "targets.csv"
    targets.write_text("x_mm,y_mm,z_mm\n600,0,400\n")
    capsys.readouterr()
    assert main(["compensate", str(out), str(targets), "-o", str(tmp_path / "j.csv")]) == 2
    assert "holds two tools" in capsys.readouterr().err
