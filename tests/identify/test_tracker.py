"""Tracker points: the identification recovers a simulated truth, weighs by sigma, and its
Huber option down-weights outliers (multical.identify.tracker)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from multical.identify.compliance import TrackerCompliance, tracker_compliance
from multical.identify.parameters import error_names
from multical.identify.tracker import calibrate_tracker, target_in_base_mm, tracker_predictor
from multical.kinematics.mdh import chain
from multical.kinematics.transforms import exp_so3, inv_T, make_T
from multical.measurement.errors import InputError
from multical.measurement.tracker import TrackerSession
from multical.robots.presets import preset

TARGET_MM = np.array([35.0, -20.0, 95.0])  # off the flange axis
T_I_BASE = make_T(exp_so3([0.3, -0.2, 1.0]), [1500.0, -3000.0, 200.0])
# What the structure leaves for a 6R UR arm with an off-axis target: 4 per link for links 1-5,
# less theta1/d1 (the frame), with beta instead of d on the parallel 2-3-4 axes; link 6 is
# taken up by the target.
IDENTIFIED = [
    "da1", "dalpha1", "dtheta2", "dd2", "da2", "dalpha2", "dbeta2", "dtheta3", "da3",
    "dalpha3", "dbeta3", "dtheta4", "da4", "dalpha4", "dtheta5", "dd5", "da5", "dalpha5",
]  # fmt: skip


def _truth_errors(rng: np.random.Generator, names: list[str]) -> np.ndarray:
    e = np.zeros(30)
    all_names = error_names(6)
    for n in names:
        angle = n.startswith(("dtheta", "dalpha", "dbeta"))
        e[all_names.index(n)] = rng.normal(0, 1e-3 if angle else 0.5)
    return e


def _session(
    n: int,
    seed: int = 1,
    target: np.ndarray = TARGET_MM,
    sigma: np.ndarray | None = None,
    noise: np.ndarray | None = None,
) -> tuple[TrackerSession, np.ndarray, np.ndarray]:
    """A UR10e with errors on the identifiable set, n random joints, points in I."""
    rng = np.random.default_rng(seed)
    robot = preset("ur10e")
    q = rng.uniform(-np.pi, np.pi, (n, 6))
    e = _truth_errors(rng, IDENTIFIED)
    mdh_true = (robot.mdh.ravel() + e).reshape(6, 5)
    f = target_in_base_mm(mdh_true, target, q)
    m = f @ T_I_BASE[:3, :3].T + T_I_BASE[:3, 3]
    if noise is not None:
        m = m + noise
    s = TrackerSession(robot, q, m, sigma, np.array([0.0, 0.0, 100.0]))
    return s, e, mdh_true


def test_noise_free_points_recover_the_truth_to_1e_6():
    s, e, _ = _session(60)
    res = calibrate_tracker(s)
    assert res.success
    assert [n for n in res.identified if n.startswith("d")] == IDENTIFIED
    assert res.rank == 27  # 18 errors, the 3-D target, the 6-dof instrument frame
    found = np.array([res.errors[n] for n in IDENTIFIED])
    truth = e[[error_names(6).index(n) for n in IDENTIFIED]]
    assert np.abs(found - truth).max() < 1e-6
    assert np.abs(res.target_frameN_mm - TARGET_MM).max() < 1e-6
    assert np.abs(res.T_base_I - inv_T(T_I_BASE)).max() < 1e-6
    assert res.residual_stats()["max_mm"] < 1e-6
    # every held error says what takes it up: link 6 is the target's
    assert "target_z" in res.left_out["dd6"]
    assert "I_rz" in res.left_out["dtheta1"]


def test_a_target_on_the_last_axis_loses_its_turn_about_it_and_says_so():
    s, _, mdh_true = _session(60, target=np.array([0.0, 0.0, 95.0]))
    res = calibrate_tracker(s)
    assert res.rank == 25
    assert {"dtheta5", "dalpha5"} <= set(res.left_out)
    # what it identifies still predicts the target exactly
    q = np.random.default_rng(9).uniform(-np.pi, np.pi, (50, 6))
    m = target_in_base_mm(mdh_true, np.array([0.0, 0.0, 95.0]), q)
    m = m @ T_I_BASE[:3, :3].T + T_I_BASE[:3, 3]
    assert np.abs(res.predict_I_mm(q) - m).max() < 1e-6


def _parameter_error(res, e: np.ndarray) -> float:
    truth = e[[error_names(6).index(n) for n in IDENTIFIED]]
    found = np.array([res.errors[n] for n in IDENTIFIED])
    scale = np.array(
        [1000.0 if n.startswith(("dtheta", "dalpha", "dbeta")) else 1 for n in IDENTIFIED]
    )
    return float(np.sqrt(np.mean(((found - truth) * scale) ** 2)))


def test_sigma_weighting_trusts_the_precise_points():
    n = 120
    rng = np.random.default_rng(5)
    sigma = np.where(rng.random((n, 1)) < 0.5, 0.005, 0.5) * np.ones((n, 3))
    noise = rng.normal(size=(n, 3)) * sigma
    s, e, _ = _session(n, sigma=sigma, noise=noise)
    plain = calibrate_tracker(s)
    weighted = calibrate_tracker(s, weighted=True)
    assert weighted.weighted and not plain.weighted
    assert _parameter_error(weighted, e) < 0.2 * _parameter_error(plain, e)
    # chi-square per degree of freedom near 1 when the sigmas are the noise's
    assert 0.7 < weighted.variance_factor < 1.4


def test_equal_sigmas_weigh_like_none_and_only_their_ratio_matters():
    n = 60
    rng = np.random.default_rng(6)
    noise = rng.normal(size=(n, 3)) * 0.01
    s, _, _ = _session(n, sigma=np.full((n, 3), 0.02), noise=noise)
    plain = calibrate_tracker(s)
    weighted = calibrate_tracker(s, weighted=True)
    for name in IDENTIFIED:
        assert weighted.errors[name] == pytest.approx(plain.errors[name], abs=1e-9)
    assert np.abs(weighted.target_frameN_mm - plain.target_frameN_mm).max() < 1e-9


def test_weighting_without_sigmas_is_refused_naming_the_fix():
    s, _, _ = _session(30)
    with pytest.raises(ValueError, match=r"weighted: .*no sigma_mm"):
        calibrate_tracker(s, weighted=True)


def test_huber_down_weights_injected_outliers():
    n = 100
    rng = np.random.default_rng(7)
    noise = rng.normal(size=(n, 3)) * 0.02
    bad = np.array([3, 17, 42, 66, 90])
    noise[bad] += rng.normal(size=(5, 3)) * 5.0 + 8.0
    s, _, mdh_true = _session(n, noise=noise)
    plain = calibrate_tracker(s)
    robust = calibrate_tracker(s, robust="huber")
    assert robust.robust is not None and plain.robust is None
    w = robust.robust.weights
    assert set(np.argsort(w)[:5].tolist()) == set(bad.tolist())
    assert w[bad].max() < 0.05
    report = robust.robust.to_dict()
    assert report["n_downweighted"] >= 5 and report["loss"] == "huber"
    assert {d["reading"] for d in report["most_downweighted"][:5]} == set(bad.tolist())
    # the robust fit predicts the truth far better than the plain one
    q = np.random.default_rng(8).uniform(-np.pi, np.pi, (200, 6))
    m = target_in_base_mm(mdh_true, TARGET_MM, q) @ T_I_BASE[:3, :3].T + T_I_BASE[:3, 3]
    err_plain = np.linalg.norm(plain.predict_I_mm(q) - m, axis=1).mean()
    err_robust = np.linalg.norm(robust.predict_I_mm(q) - m, axis=1).mean()
    assert err_robust < 0.2 * err_plain
    assert robust.to_dict()["weighting"]["robust"]["n_downweighted"] >= 5


def test_huber_on_clean_points_changes_little():
    n = 80
    noise = np.random.default_rng(10).normal(size=(n, 3)) * 0.02
    s, e, _ = _session(n, noise=noise)
    plain = calibrate_tracker(s)
    robust = calibrate_tracker(s, robust="huber")
    assert _parameter_error(robust, e) < 1.3 * _parameter_error(plain, e)


def test_bad_options_name_the_field():
    s, _, _ = _session(30)
    with pytest.raises(ValueError, match="robust: "):
        calibrate_tracker(s, robust="cauchy")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="parameters: unknown error 'dq1'"):
        calibrate_tracker(s, parameters=["dq1"])


def test_the_answer_is_scipy_least_squares_optimum():
    """The same residual handed to scipy.optimize.least_squares (absolute rotation vector,
    3-point differences, tolerances at round-off) reaches the same optimum."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    n = 80
    rng = np.random.default_rng(11)
    sigma = rng.uniform(0.01, 0.05, (n, 3))
    s, _, _ = _session(n, sigma=sigma, noise=rng.normal(size=(n, 3)) * sigma)
    ours = calibrate_tracker(s, weighted=True)
    all_names = error_names(6)
    sel = np.array([all_names.index(name) for name in ours.errors])
    k = len(sel)

    def residual(x: np.ndarray) -> np.ndarray:
        mdh = s.robot.mdh.ravel().copy()
        mdh[sel] += x[:k]
        f = target_in_base_mm(mdh.reshape(6, 5), x[k : k + 3], s.joints_rad)
        R = Rotation.from_rotvec(x[k + 3 : k + 6]).as_matrix()
        return ((f @ R.T + x[k + 6 :] - s.points_I_mm) / sigma).ravel()

    T0 = inv_T(ours.T_base_I)
    start = np.concatenate(
        [np.zeros(k), s.target_frameN_mm, Rotation.from_matrix(T0[:3, :3]).as_rotvec(), T0[:3, 3]]
    )
    start[k + 6 :] += 5.0  # 5 mm away in the frame, from the nominal errors
    ref = least_squares(
        residual, start, jac="3-point", method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15
    )
    found = np.array(list(ours.errors.values()))
    scale = np.array(
        [1000.0 if nm.startswith(("dtheta", "dalpha", "dbeta")) else 1.0 for nm in ours.errors]
    )
    # (mm, angles as mm at 1 m): scipy's stopping point is within 2e-8 of ours here, and ours
    # is the lower cost
    assert np.abs((found - ref.x[:k]) * scale).max() < 1e-7
    assert np.abs(ours.target_frameN_mm - ref.x[k : k + 3]).max() < 1e-7
    at_ours = np.concatenate(
        [found, ours.target_frameN_mm, Rotation.from_matrix(T0[:3, :3]).as_rotvec(), T0[:3, 3]]
    )
    r = residual(at_ours)
    assert 0.5 * float(r @ r) <= ref.cost * (1 + 1e-9)


def test_multical_calibrate_runs_a_tracker_session(tmp_path, capsys):
    import json

    from multical.cli.main import main

    n = 40
    noise = np.random.default_rng(12).normal(size=(n, 3)) * 0.01
    noise[7] += 10.0
    s, _, _ = _session(n, sigma=np.full((n, 3), 0.01), noise=noise)
    path, out = tmp_path / "t.json", tmp_path / "r.json"
    s.save(path)
    assert main(["calibrate", str(path), "--weighted", "--robust", "huber", "-o", str(out)]) == 0
    text = " ".join(capsys.readouterr().out.split())  # the console wraps long lines
    assert "identified 27 of 39 unknowns" in text and "huber: threshold" in text
    doc = json.loads(out.read_text())
    assert doc["format"] == "multical.tracker-result/1"
    assert doc["rank"] == 27 and doc["weighting"]["sigma"] is True
    assert doc["weighting"]["robust"]["most_downweighted"][0]["reading"] == 7
    assert "dd6" in doc["left_out"]


def test_multical_calibrate_refuses_what_a_tracker_session_cannot_do(tmp_path, capsys):
    from multical.cli.main import main

    s, _, _ = _session(20)
    path = tmp_path / "t.json"
    s.save(path)
    assert main(["calibrate", str(path), "--model", "compliant"]) == 0  # masses from the table
    assert "masses: preset table" in capsys.readouterr().out
    assert main(["calibrate", str(path), "--identify-rod-sag"]) == 2
    assert "tracker sessions have no rod" in " ".join(capsys.readouterr().err.split())
    assert main(["calibrate", str(path), "--weighted"]) == 2
    assert "carry no sigma_mm" in capsys.readouterr().err


def test_multical_score_takes_a_tracker_result_on_held_out_points(tmp_path, capsys):
    from multical.cli.main import main

    s, _, _ = _session(60, noise=np.random.default_rng(13).normal(size=(60, 3)) * 0.01)
    cal, held = tmp_path / "cal.json", tmp_path / "held.json"
    s.subset(np.arange(40)).save(cal)
    s.subset(np.arange(40, 60)).save(held)
    result = tmp_path / "r.json"
    assert main(["calibrate", str(cal), "-o", str(result)]) == 0
    capsys.readouterr()
    assert main(["score", str(result), str(held)]) == 0
    out = capsys.readouterr().out
    assert "instrument frame" in out and "95 % interval" in out and "n = 20" in out
    mean = float(out.split("mean ")[-1].split(" mm")[0])
    assert 0.0 < mean < 0.05  # 0.01 mm noise per coordinate
    # a tracker result is not scored on a device session or a CSV
    assert main(["score", str(result), str(tmp_path / "missing.csv")]) == 2


def test_the_result_file_is_strict_json_without_spare_equations(tmp_path):
    import json

    s, _, _ = _session(9)  # 27 equations for 27 unknowns: no degrees of freedom left
    res = calibrate_tracker(s)
    assert any("no spare equations" in w for w in res.warnings)
    path = tmp_path / "r.json"
    res.save(path)
    doc = json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert doc["weighting"]["variance_factor"] is None


# --- poses: the probe's orientation as well ------------------------------------------------

R_N_PROBE = exp_so3([0.2, -0.4, 0.5])  # the probe's orientation on the flange (frame N)
ON_AXIS_MM = np.array([0.0, 0.0, 95.0])


def _pose_session(
    n: int,
    seed: int = 3,
    target: np.ndarray = ON_AXIS_MM,
    poses: np.ndarray | None = None,
    compliance: TrackerCompliance | None = None,
    c_true: np.ndarray | None = None,
) -> tuple[TrackerSession, np.ndarray]:
    """A UR10e with errors, the probe's pose in I (its origin on the flange axis, as the
    UR10 data's T-Mac); ``poses`` (n,) bool marks the readings that carry the orientation."""
    rng = np.random.default_rng(seed)
    robot = preset("ur10e")
    q = rng.uniform(-np.pi, np.pi, (n, 6))
    e = _truth_errors(rng, IDENTIFIED)
    mdh_true = (robot.mdh.ravel() + e).reshape(6, 5)
    q_links = q
    if compliance is not None and c_true is not None:
        q_links = q + compliance.deflection_rad(robot.mdh, q, c_true)
    f = target_in_base_mm(mdh_true, target, q_links)
    m = f @ T_I_BASE[:3, :3].T + T_I_BASE[:3, 3]
    RN = np.transpose(chain(mdh_true, q_links).frames[6, :, :, :3], (1, 0, 2))
    R = np.einsum("ab,nbc,cd->nad", T_I_BASE[:3, :3], RN, R_N_PROBE)
    if poses is not None:
        R[~poses] = np.nan
    s = TrackerSession(robot, q, m, None, np.array([0.0, 0.0, 100.0]), R_I_probe=R)
    return s, e


def _check_truth(res, e: np.ndarray, target: np.ndarray) -> None:
    all_names = error_names(6)
    assert max(abs(v - e[all_names.index(n)]) for n, v in res.errors.items()) < 1e-6
    assert np.abs(res.target_frameN_mm - target).max() < 1e-6
    assert np.abs(res.T_base_I - inv_T(T_I_BASE)).max() < 1e-6
    assert np.abs(res.R_frameN_probe - R_N_PROBE).max() < 1e-6
    assert res.residual_stats()["max_mm"] < 1e-6


def test_noise_free_poses_with_the_probe_on_the_axis_identify_27_and_the_tool():
    target = np.array([0.0, 0.0, 95.0])
    s, e = _pose_session(60, target=target)
    res = calibrate_tracker(s)
    assert res.success
    # the orientation shows the last axis's direction: dtheta5 and dalpha5 come back
    assert [n for n in res.identified if n.startswith("d")] == IDENTIFIED
    assert res.rank == 30  # 18 errors, the 3-D target, the 6-dof frame: 27; the tool's turn: 3
    assert {"tool_rx", "tool_ry", "tool_rz"} <= set(res.identified)
    assert "tool_rz" in res.left_out["dtheta6"]
    _check_truth(res, e, target)
    assert res.residual_stats()["max_orientation_mrad"] < 1e-6
    # the same readings as points alone lose the turn about the axis
    points = TrackerSession(s.robot, s.joints_rad, s.points_I_mm, None, s.target_frameN_mm)
    assert calibrate_tracker(points).rank == 25


def test_a_mixed_session_of_points_and_poses_recovers_the_truth():
    poses = np.zeros(60, dtype=bool)
    poses[::3] = True  # every third reading has the orientation
    target = np.array([35.0, -20.0, 95.0])
    s, e = _pose_session(60, seed=5, target=target, poses=poses)
    assert s.pose_mask.sum() == 20
    res = calibrate_tracker(s)
    assert res.success and res.rank == 30
    _check_truth(res, e, target)
    rot = res.residual_rot_rad
    assert rot is not None and np.isnan(rot[~poses]).all() and np.isfinite(rot[poses]).all()


def test_the_pose_jacobian_matches_finite_differences():
    from multical.identify.tracker import _initial_state, _Model, _retract

    poses = np.arange(20) % 2 == 0
    comp = tracker_compliance("ur10_cb", "lumped")
    s, _ = _pose_session(20, seed=2, target=np.array([30.0, 10.0, 90.0]), poses=poses)
    model = _Model(s, np.arange(30), comp)
    rng = np.random.default_rng(0)
    state = _initial_state(model, s)
    x0 = rng.normal(0, 1e-3, model.n_unknowns)
    state = _retract(state, x0, model)
    _, J = model.evaluate(state)
    h = 1e-6
    for j in range(model.n_unknowns):
        dx = np.zeros(model.n_unknowns)
        dx[j] = h
        rp, _ = model.evaluate(_retract(state, dx, model))
        rm, _ = model.evaluate(_retract(state, -dx, model))
        fd = (rp - rm) / (2 * h)
        fd[~poses, 3:] = 0.0  # a point's orientation rows carry no equation
        Jj = J[:, :, j].copy()
        Jj[~poses, 3:] = 0.0
        scale = max(1.0, float(np.abs(Jj).max()))
        assert np.abs(fd - Jj).max() < 1e-5 * scale, j


def test_orientation_weights_by_sigma_and_by_the_lever():
    s, _ = _pose_session(30)
    with pytest.raises(InputError, match="weighted"):
        calibrate_tracker(s, weighted=True)  # neither sigma_mm nor sigma_deg
    with pytest.raises(InputError, match="orientation_lever_mm"):
        calibrate_tracker(s, orientation_lever_mm=0.0)
    sig = TrackerSession(
        s.robot, s.joints_rad, s.points_I_mm, np.full((30, 3), 0.01), s.target_frameN_mm,
        R_I_probe=s.R_I_probe, sigma_rot_rad=np.full(30, 5e-5),
    )  # fmt: skip
    assert calibrate_tracker(sig, weighted=True).rank == 30
    # unweighted, a rad of orientation residual weighs as lever mm: with the measured
    # orientations turned by 1 mrad (which the frame cannot take up without moving the
    # points), a longer lever trades position residual for orientation residual
    assert s.R_I_probe is not None
    R_off = np.einsum(
        "ab,nbc->nac", np.asarray(exp_so3([0.0, 0.0, 1e-3]), dtype=float), s.R_I_probe
    )
    off = TrackerSession(s.robot, s.joints_rad, s.points_I_mm, None, s.target_frameN_mm,
                         R_I_probe=R_off)  # fmt: skip
    stats = [
        calibrate_tracker(off, parameters=[], orientation_lever_mm=lever).residual_stats()
        for lever in (10.0, 100.0, 1000.0)
    ]
    rot = [st["rms_orientation_mrad"] for st in stats]
    pos = [st["rms_mm"] for st in stats]
    assert rot[0] > rot[1] > rot[2] and pos[0] < pos[1] < pos[2]
    res = calibrate_tracker(off, parameters=[])
    assert res.to_dict()["weighting"]["orientation_lever_mm"] == 100.0


def test_compliance_is_identified_with_the_geometry_noise_free():
    comp = tracker_compliance("ur10_cb", "preset")
    c_true = np.array([2e-6, 3e-6, 4e-6])  # rad per N m: a UR10's order of magnitude
    target = np.array([0.0, 0.0, 95.0])
    s, e = _pose_session(80, seed=7, target=target, compliance=comp, c_true=c_true)
    res = calibrate_tracker(s, compliance=comp)
    assert res.success
    assert {"c2", "c3", "c4"} <= set(res.identified)
    assert np.abs(res.compliance_c - c_true).max() < 1e-9
    _check_truth(res, e, target)
    # the result file predicts with the deflection, as the result object does
    predict = tracker_predictor(json.loads(json.dumps(res.to_dict())))
    q = np.random.default_rng(1).uniform(-np.pi, np.pi, (10, 6))
    assert np.abs(predict(q) - res.predict_I_mm(q)).max() < 1e-9
    # and the geometric model cannot take the deflection up
    assert calibrate_tracker(s).residual_stats()["max_mm"] > 1e-3


def test_joint_harmonics_are_identified_with_the_geometry_noise_free():
    from multical.identify.compliance import joint_harmonics

    # periodic joint errors: 1, 2 and 30 cycles per revolution on joints 1-3 and 5
    comp = joint_harmonics("ur10_cb", (1, 2, 3, 5), (1, 2, 30))
    assert comp.n_params == 24 and comp.names[:2] == ["h1_s1", "h1_c1"]
    c_true = np.random.default_rng(4).normal(0.0, 3e-4, comp.n_params)  # rad
    target = np.array([35.0, -20.0, 95.0])
    s, e = _pose_session(120, seed=9, target=target, compliance=comp, c_true=c_true)
    res = calibrate_tracker(s, compliance=comp)
    assert res.success
    assert res.compliance is not None
    # every harmonic is identified, the 1-cycle ones of joint 1 too (the fixed-angle part of
    # joint 1's error is dtheta1's, which the frame takes; a turn with q1 is not)
    assert res.compliance.names == comp.names
    truth = dict(zip(comp.names, c_true, strict=True))
    got = dict(zip(res.compliance.names, res.compliance_c, strict=True))
    assert max(abs(got[n] - truth[n]) for n in got) < 1e-6
    _check_truth(res, e, target)
    assert res.residual_stats()["max_orientation_mrad"] < 1e-6
    # the result file predicts with the harmonics, as the result object does
    predict = tracker_predictor(json.loads(json.dumps(res.to_dict())))
    q = np.random.default_rng(1).uniform(-np.pi, np.pi, (10, 6))
    assert np.abs(predict(q) - res.predict_I_mm(q)).max() < 1e-9
    # and the geometric model cannot take them up
    assert calibrate_tracker(s).residual_stats()["max_mm"] > 1e-2


def test_a_prior_on_the_harmonics_fixes_more_of_them_than_the_readings_can():
    from multical.identify.compliance import joint_harmonics

    # 6 joints x 20 harmonics x 2 = 240 coefficients from 20 poses (120 equations)
    comp = joint_harmonics("ur10_cb", tuple(range(1, 7)), tuple(range(1, 21)), 1e-4)
    s, _ = _pose_session(20, seed=11, target=np.array([35.0, -20.0, 95.0]))
    res = calibrate_tracker(s, compliance=comp)
    assert res.success
    assert res.compliance is not None and res.compliance.n_params == 240
    # noise-free geometric readings: the prior keeps the harmonics at zero
    assert np.abs(res.compliance_c).max() < 1e-9
    assert res.residual_stats()["max_mm"] < 1e-6
    with pytest.raises(InputError, match="harmonic_prior_rad"):
        joint_harmonics("ur10_cb", (2,), (1,), 0.0)
    with pytest.raises(InputError, match="harmonics"):
        joint_harmonics("ur10_cb", (2,), (0,))
