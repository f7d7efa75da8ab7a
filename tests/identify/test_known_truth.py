"""Known-truth identification: simulated sessions with known errors through every method."""

from __future__ import annotations

import numpy as np
import pytest

import multical
from multical.identify.noise import NoiseModel
from multical.identify.parameters import default_error_mask
from multical.kinematics.mdh import THETA, fk_tcp, tcp_jacobian
from multical.kinematics.transforms import apply_T, inv_T, log_so3
from multical.measurement.session import Session
from multical.simulate import SimulationNoise, simulate_session, simulate_validation
from multical.validation import accuracy

NO_NOISE = SimulationNoise(sensor_mm=0.0, encoder_rad=0.0, datum_mm=0.0)


def _true_x(result: multical.CalibrationResult | None, truth) -> np.ndarray:
    """True values of the result's unknowns (errors; pose increments are 0 at the truth)."""
    mask = default_error_mask(truth.tcp_mdh).ravel()
    return truth.errors.ravel()[mask]


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"initial_frame": "eq4"},
        {"linear_step": False},
        {"noise": NoiseModel(sensor_mm=0.003, datum_mm=0.017)},
    ],
    ids=["default", "eq4-start", "no-linear-step", "weighted"],
)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_free_session_recovers_true_errors(options, seed):
    session, truth = simulate_session(per_position=6, noise=NO_NOISE, seed=seed)
    result = multical.calibrate(session, **options)
    assert result.success, result.message
    k = len(result.names) - 6
    np.testing.assert_allclose(result.x[:k], _true_x(result, truth), atol=1e-6)
    np.testing.assert_allclose(result.T_base_W, truth.T_base_W, atol=1e-6)
    assert result.residual_stats()["max_mm"] < 1e-6
    assert result.rank == 27
    assert not any("identifiable" in w for w in result.warnings), result.warnings


def test_calibration_removes_the_error_on_held_out_configurations():
    noise = SimulationNoise(sensor_mm=0.003, datum_mm=0.017)
    session, truth = simulate_session(per_position=8, noise=noise, seed=11)
    result = multical.calibrate(session)
    q, measured = simulate_validation(truth, session.robot, 100, seed=12)
    before = accuracy(fk_tcp(session.tcp_mdh, q), measured)
    after = accuracy(fk_tcp(result.tcp_mdh, q), measured)
    assert before.mean_mm > 1.0
    assert after.mean_mm < 0.15 and after.mean_mm < before.mean_mm / 10


def test_rod_and_fixture_pose_are_arbitrary():
    """The device need not be placed accurately: another pose and rod are identified too."""
    from multical.kinematics.transforms import from_rpy_rad, make_T
    from multical.robots import Rod

    T = make_T(from_rpy_rad(np.deg2rad([1.5, -2.0, 40.0])), [300.0, -250.0, 50.0])
    session, truth = simulate_session(
        rod=Rod(275.0, 425.0, 90.0), T_base_W=T, per_position=6, noise=NO_NOISE, seed=5
    )
    result = multical.calibrate(session)
    np.testing.assert_allclose(result.T_base_W, T, atol=1e-6)
    np.testing.assert_allclose(result.x[:21], _true_x(result, truth), atol=1e-6)


def _fixed_geometry(seed: int = 0, per_position: int = 8):
    """One configuration set, reused: the statistics then concern noise alone."""
    session, _ = simulate_session(per_position=per_position, noise=NO_NOISE, seed=seed)
    return session.joints_rad, session.position_index


def _coverage(n_seeds: int) -> tuple[float, float]:
    q, pos = _fixed_geometry()
    inside1 = inside3 = total = 0
    for seed in range(n_seeds):
        noise = SimulationNoise(sensor_mm=0.003)
        session, truth = simulate_session(
            noise=noise, seed=100 + seed, configurations_rad=q, position_index=pos
        )
        result = multical.calibrate(session)
        k = len(result.names) - 6
        z = np.abs(result.x[:k] - _true_x(result, truth)) / result.std_errors[:k]
        inside1 += int(np.sum(z <= 1.0))
        inside3 += int(np.sum(z <= 3.0))
        total += k
    return inside1 / total, inside3 / total


def test_standard_errors_cover_the_truth_at_the_expected_rate():
    """With iid sensor noise the unweighted standard errors are exact: the truth lies within
    1 sigma 68.3 % and within 3 sigma 99.73 % of the time (bounds allow the sampling spread
    of 60 seeds x 21 errors, which are correlated within a seed)."""
    within1, within3 = _coverage(60)
    assert 0.61 <= within1 <= 0.75, within1
    assert within3 >= 0.985, within3


@pytest.mark.slow
def test_standard_error_coverage_many_seeds():
    within1, within3 = _coverage(400)
    assert 0.65 <= within1 <= 0.715, within1
    assert within3 >= 0.993, within3


def _crb_study(n_seeds: int):
    """Estimates over seeds, unweighted and weighted, with a dominant per-mounting datum error."""
    q, pos = _fixed_geometry(seed=3, per_position=6)
    sim = SimulationNoise(sensor_mm=0.003, encoder_rad=float(np.deg2rad(0.001)), datum_mm=0.03)
    model = NoiseModel(sensor_mm=sim.sensor_mm, encoder_rad=sim.encoder_rad, datum_mm=sim.datum_mm)
    errors = None
    est_u, est_w = [], []
    for seed in range(n_seeds):
        session, truth = simulate_session(
            noise=sim, seed=500 + seed, configurations_rad=q, position_index=pos, errors=errors
        )
        errors = truth.errors  # same truth every seed: only the noise varies
        est_u.append(multical.calibrate(session).x[:21] - _true_x(None, truth))
        est_w.append(multical.calibrate(session, noise=model).x[:21] - _true_x(None, truth))
    # Cramer-Rao bound at the truth: (J^T Sigma^-1 J)^-1 of the weighted problem.
    crb_result = multical.calibrate(
        Session(
            session.robot,
            session.rod,
            session.fixture_positions_W_mm,
            pos,
            q,
            _exact_displacements(session, truth),
        ),
        noise=model,
    )
    crb_se = crb_result.std_errors[:21]
    return np.array(est_u), np.array(est_w), crb_se


def _exact_displacements(session: Session, truth) -> np.ndarray:
    p_W = apply_T(inv_T(truth.T_base_W), fk_tcp(truth.tcp_mdh, session.joints_rad))
    return p_W - session.fixture_positions_W_mm[session.position_index]


def test_weighted_solve_approaches_the_cramer_rao_bound():
    est_u, est_w, crb_se = _crb_study(120)
    var_w = est_w.var(axis=0)
    var_u = est_u.var(axis=0)
    ratio = var_w / crb_se**2
    # Sampling spread of a variance from 120 draws is ~13 %; the mean over 21 errors is tighter.
    assert 0.8 <= float(np.mean(ratio)) <= 1.25, ratio
    assert np.all(ratio < 1.8), ratio
    # Ignoring the correlated datum error costs accuracy (trace of the scaled covariance).
    assert np.sum(var_u / crb_se**2) > 1.2 * np.sum(ratio)


def test_unidentifiable_configuration_set_is_named():
    """Every reading with the same wrist joints: links 4-6 collapse into one fixed offset."""
    session, _ = simulate_session(per_position=6, noise=NO_NOISE, seed=4)
    rng = np.random.default_rng(0)
    wrist = np.deg2rad([20.0, 60.0, -30.0])
    tcp = session.tcp_mdh
    T = multical.simulate.default_T_base_W()
    q_all, pos_all = [], []
    for j, P in enumerate(session.fixture_positions_W_mm):
        target = apply_T(T, P)
        found = 0
        for _ in range(200):
            q = np.concatenate([rng.uniform(-np.pi, np.pi, 3) * [1, 0.7, 0.7], wrist])
            for _ in range(50):  # Newton on joints 1-3 only
                p, J = tcp_jacobian(tcp, q[None])
                J3 = J[0][:, THETA::5][:, :3]
                q[:3] += np.linalg.lstsq(J3, target - p[0], rcond=None)[0]
            if (
                np.linalg.norm(fk_tcp(tcp, q[None])[0] - target) < 1e-8
                and session.robot.within_limits(q[None])[0]
            ):
                q_all.append(q.copy())
                pos_all.append(j)
                found += 1
                if found == 3:
                    break
    q_arr, pos_arr = np.array(q_all), np.array(pos_all)
    assert len(q_arr) >= 10
    sim, _ = simulate_session(
        noise=SimulationNoise(sensor_mm=0.003),
        seed=9,
        configurations_rad=q_arr,
        position_index=pos_arr,
    )
    result = multical.calibrate(sim)
    assert result.rank < 27
    text = " ".join(result.warnings)
    assert "not identifiable" in text
    wrist_names = {
        "dtheta4",
        "dd4",
        "da4",
        "dalpha4",
        "dtheta5",
        "dd5",
        "da5",
        "dalpha5",
        "dtheta6",
        "dd6",
        "da6",
    }
    named = {n for n in wrist_names if n in text}
    assert len(named) >= 3, text
    # Unidentified errors carry no standard error, rather than a misleading small one.
    k = len(result.names) - 6
    nan_names = {
        n
        for n, se in zip(result.names[:k], result.std_errors[:k], strict=True)
        if not np.isfinite(se)
    }
    # ... and they lie in the arm beyond the shoulder (links 2-6), never the pose or link 1.
    arm = {n for n in result.names[:k] if n[-1] in "23456"}
    assert nan_names and nan_names <= arm, nan_names
    # The fit itself still explains the readings to the noise level.
    assert result.residual_stats()["rms_mm"] < 0.02


def test_all_parameters_names_what_cannot_be_identified():
    session, _ = simulate_session(per_position=8, noise=SimulationNoise(sensor_mm=0.003), seed=2)
    result = multical.calibrate(session, parameters="all")
    assert result.rank == 27
    text = " ".join(result.warnings)
    for name in ("dtheta1", "dd1", "dalpha6", "dbeta6"):
        assert name in text, (name, text)
    default = multical.calibrate(session)
    q = np.deg2rad(np.random.default_rng(3).uniform(-90, 90, (50, 6)))
    # Same model class, same fit: predictions agree with the minimal parametrisation.
    np.testing.assert_allclose(fk_tcp(result.tcp_mdh, q), fk_tcp(default.tcp_mdh, q), atol=1e-6)


def test_initial_frames_on_the_coplanar_fixture():
    """Why Kabsch is the default: the fixture's datums are nearly coplanar, which leaves the
    paper's affine fit (Eq. 4) without a well-defined third axis."""
    from multical.identify.initial import InitialFrame, initial_frame

    errs: dict[InitialFrame, list[float]] = {"kabsch": [], "eq4": []}
    for seed in range(6):
        session, truth = simulate_session(
            per_position=6, seed=seed, noise=SimulationNoise(0.003, 0.0, 0.017)
        )
        p_n = fk_tcp(session.tcp_mdh, session.joints_rad)
        for method, acc in errs.items():
            T = initial_frame(session.p_W_mm, p_n, method)
            acc.append(float(np.linalg.norm(log_so3(T[:3, :3].T @ truth.T_base_W[:3, :3]))))
    assert np.median(errs["kabsch"]) < np.deg2rad(0.5)
    assert np.median(errs["eq4"]) > 10 * np.median(errs["kabsch"])


def test_two_mounting_positions_leave_only_the_rotation_about_their_line():
    """Two datums fix W's orientation except about their line. No robot error is pinned for
    it (the pose is a nuisance, left to the damping), that rotation gets no standard error,
    and the noise-free robot model is still recovered."""
    from multical.simulate import PAPER_FIXTURE_W_MM

    session, truth = simulate_session(
        fixture_W_mm=PAPER_FIXTURE_W_MM[[0, 4]], per_position=15, noise=NO_NOISE, seed=1
    )
    result = multical.calibrate(session)
    assert result.rank == 26
    k = len(result.names) - 6
    no_se = [n for n, se in zip(result.names, result.std_errors, strict=True) if np.isnan(se)]
    assert no_se and all(n.startswith("W_r") for n in no_se), no_se
    assert np.all(np.isfinite(result.std_errors[:k]))
    assert any("2 mounting position" in w for w in result.warnings), result.warnings
    q, measured = simulate_validation(truth, session.robot, 100, noise_mm=0.0, seed=7)
    assert accuracy(fk_tcp(result.tcp_mdh, q), measured).max_mm < 0.01


def test_one_mounting_position_says_what_it_cannot_do():
    """Aligned readings at one position: a point constraint. Any least-squares answer fits the
    readings and may be far off elsewhere; the result must say so, not look trustworthy."""
    from multical.simulate import PAPER_FIXTURE_W_MM
    from multical.simulate.alignment import Alignment

    session, _ = simulate_session(
        fixture_W_mm=PAPER_FIXTURE_W_MM[[0]],
        per_position=15,
        noise=SimulationNoise(sensor_mm=0.003),
        seed=1,
        alignment=Alignment(),
    )
    result = multical.calibrate(session)
    text = " ".join(result.warnings)
    assert "orientation about 3 axis" in text and "1 mounting position" in text, text


def test_two_positions_restart_escapes_the_wrong_minimum():
    """A robot of the simulation study's positions sweep (two positions, sensor noise only)
    whose single-start solve stopped in a wrong minimum of the free rotation (1.2 mm rms
    residuals): the restarts about the datums' line find the right one."""
    import importlib

    from multical.simulate import PAPER_FIXTURE_W_MM

    study = importlib.import_module("multical.simulate.study")
    spec = [
        s for s in study.positions_specs(12, 0) if s.study == "positions-ideal" and s.positions == 2
    ][2]
    virtual = study._virtual_robot(spec)
    rng = np.random.default_rng([spec.seed, spec.trial, 1, spec.stream])
    session, _ = simulate_session(
        virtual=virtual,
        per_position=15,
        fixture_W_mm=PAPER_FIXTURE_W_MM[[0, 4]],
        noise=SimulationNoise(spec.sigma1_mm, 0, 0),
        seed=rng,
    )
    result = multical.calibrate(session)
    assert result.residual_stats()["rms_mm"] < 0.02
