"""Task-space (I-optimal) design, predicted accuracy and the adaptive recalibration policy."""

from __future__ import annotations

import numpy as np
import pytest

from multical.identify.calibrate import calibrate
from multical.identify.prediction import (
    TaskVolume,
    predict_from_covariance,
    rigid_motion_basis,
    task_jacobian,
)
from multical.identify.result import load_result
from multical.kinematics.mdh import fk_tcp
from multical.planning.adaptive import next_batch, target_from_warning
from multical.planning.collision import Cell
from multical.planning.design import design_rows
from multical.planning.detmax import detmax
from multical.planning.plan import make_plan, task_design
from multical.planning.pool import Pool, generate_pool
from multical.planning.taskspace import (
    DeviceNoise,
    TaskDesign,
    _inv,
    _scores,
    exchange,
    greedy_path,
    select,
)
from multical.robots import Rod, staubli_tx90
from multical.simulate.adaptive import run_adaptive
from multical.simulate.session import (
    PAPER_FIXTURE_W_MM,
    SimulationNoise,
    default_T_base_W,
    random_errors,
    simulate_session,
    workspace_configurations,
)
from multical.validation import registered_errors

ROBOT, ROD = staubli_tx90(), Rod(125.0, 500.0, 90.0)
MDH = ROD.tcp_mdh(ROBOT.mdh)


@pytest.fixture(scope="module")
def cell() -> Cell:
    return Cell(default_T_base_W(), PAPER_FIXTURE_W_MM)


@pytest.fixture(scope="module")
def pool(cell: Cell) -> Pool:
    return generate_pool(ROBOT, ROD, cell, latitude_step_deg=30.0, roll_step_deg=60.0)


@pytest.fixture(scope="module")
def design(cell: Cell, pool: Pool) -> TaskDesign:
    task = TaskVolume.workspace(ROBOT.joint_limits_rad, MDH, 120, seed=3)
    return task_design(ROBOT, ROD, cell, pool, task)


def test_woodbury_scores_equal_recomputed_criterion(design: TaskDesign) -> None:
    start = np.arange(0, len(design.A), max(1, len(design.A) // 15))[:15]
    M = design.information(start)
    phi0 = float(np.trace(design.W @ np.linalg.inv(M)))
    fast_add = _scores(design, _inv(M), design.A, +1.0)
    slow_add = [np.trace(design.W @ np.linalg.inv(M + g.T @ g)) - phi0 for g in design.A]
    np.testing.assert_allclose(fast_add, slow_add, rtol=1e-7, atol=1e-12 * phi0)
    fast_rem = _scores(design, _inv(M), design.A[start], -1.0)
    slow_rem = [np.trace(design.W @ np.linalg.inv(M - g.T @ g)) - phi0 for g in design.A[start]]
    np.testing.assert_allclose(fast_rem, slow_rem, rtol=1e-6, atol=1e-12 * phi0)


def test_rigid_motions_are_not_task_error() -> None:
    p = np.random.default_rng(0).normal(0, 500, (40, 3))
    B = rigid_motion_basis(p)
    np.testing.assert_allclose(B.T @ B, np.eye(6), atol=1e-12)
    omega, v = np.array([1e-3, -2e-3, 5e-4]), np.array([0.3, -0.1, 0.2])
    rigid = (np.cross(omega, p) + v).ravel()
    np.testing.assert_allclose(rigid - B @ (B.T @ rigid), 0.0, atol=1e-12)


def test_registered_task_jacobian_has_no_rigid_part() -> None:
    task = TaskVolume.workspace(ROBOT.joint_limits_rad, MDH, 50, seed=1)
    mask = np.ones(30, dtype=bool)
    QJ = task_jacobian(MDH, task, mask).reshape(-1, 30)
    B = rigid_motion_basis(fk_tcp(MDH, task.q_rad))
    np.testing.assert_allclose(B.T @ QJ, 0.0, atol=1e-9)


def test_prediction_moments_match_the_covariance() -> None:
    rng = np.random.default_rng(2)
    QJ = rng.normal(0, 1, (30, 3, 5))
    A = rng.normal(0, 0.01, (5, 5))
    cov = A @ A.T
    pred = predict_from_covariance(QJ, cov)
    exact_rms = np.sqrt(np.einsum("tak,kl,tal->", QJ, cov, QJ) / 30)
    assert pred.rms_mm == pytest.approx(exact_rms, rel=1e-12)
    assert pred.robot_mean_p10_mm < pred.robot_mean_median_mm < pred.robot_mean_p90_mm
    assert pred.mean_mm < pred.rms_mm < pred.p95_mm


def test_i_optimal_beats_the_d_optimal_set_on_its_criterion(
    cell: Cell, pool: Pool, design: TaskDesign
) -> None:
    G = design_rows(MDH, pool.q_rad, cell.T_base_W)
    for n in (12, 25):
        o1 = detmax(G, n, rng=np.random.default_rng(0)).index
        sel = select(design, n, starts=(o1,))
        assert len(sel.index) == n
        assert sel.rms_mm <= design.rms_mm(o1) * (1 + 1e-12)
        # the exchange never makes a set worse
        idx, _ = exchange(design, o1)
        assert design.phi(idx) <= design.phi(o1) * (1 + 1e-12)


def test_greedy_path_falls_and_stops_at_the_target(design: TaskDesign) -> None:
    _, path = greedy_path(design, 40)
    assert np.all(np.diff(path) <= 1e-12)
    target = float(path[24])
    stop, spath = greedy_path(design, 40, target_rms_mm=target)
    assert len(stop) == 25 and spath[-1] <= target


def test_plan_with_target_reports_the_predicted_accuracy(cell: Cell, pool: Pool) -> None:
    plan = make_plan(ROBOT, ROD, cell, None, criterion="I", target_mean_mm=0.04, pool=pool)
    doc = plan.to_dict()
    assert doc["criterion"] == "I"
    assert doc["predicted_accuracy"]["mean_mm"] <= 0.04
    assert doc["predicted_accuracy"]["task_volume"] == "workspace"
    fixed = make_plan(ROBOT, ROD, cell, 20, pool=pool).to_dict()
    assert fixed["predicted_accuracy"]["p95_mm"] > fixed["predicted_accuracy"]["mean_mm"] > 0


def test_next_batch_stays_at_the_mounted_position_and_skips_unused_ones(
    design: TaskDesign,
) -> None:
    order = [0, 1, 2, 3, 4]
    step = next_batch(
        design,
        np.array([], dtype=np.int64),
        target_mean_mm=0.05,
        budget=30,
        position_order=order,
        mounted=None,
        visited=set(),
    )
    assert not step.done and step.position == step.remaining_positions[0]
    assert set(design.position_index[step.rows].tolist()) == {step.position}
    # with the first position measured and still mounted, what the plan keeps there comes first
    after = next_batch(
        design,
        step.rows,
        target_mean_mm=0.05,
        budget=30,
        position_order=order,
        mounted=step.position,
        visited=set(),
    )
    assert after.position != step.position or len(after.rows)
    assert set(after.remaining_positions) <= set(order)


def test_next_batch_checks_its_arguments(design: TaskDesign) -> None:
    with pytest.raises(ValueError, match="target_mean_mm"):
        next_batch(
            design,
            np.array([], dtype=np.int64),
            target_mean_mm=0.0,
            budget=10,
            position_order=[0],
            mounted=None,
            visited=set(),
        )
    with pytest.raises(ValueError, match="warning_level_mm"):
        target_from_warning(-1.0)
    assert target_from_warning(0.30) == pytest.approx(0.06)


def test_task_volume_errors_name_the_argument() -> None:
    with pytest.raises(ValueError, match="hi > lo"):
        TaskVolume.box(ROBOT.joint_limits_rad, MDH, np.zeros(3), np.array([0.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="at least 3"):
        TaskVolume.targets(np.zeros((2, 6)))
    lo, hi = np.array([300.0, -300.0, 0.0]), np.array([700.0, 300.0, 600.0])
    box = TaskVolume.box(ROBOT.joint_limits_rad, MDH, lo, hi, 30)
    p = fk_tcp(MDH, box.q_rad)
    assert np.all((p >= [300, -300, 0]) & (p <= [700, 300, 600]))


def test_adaptive_run_stops_at_the_target_and_meets_it_on_the_truth(
    cell: Cell, pool: Pool, design: TaskDesign
) -> None:
    rng = np.random.default_rng([11, 21])
    sess, truth = simulate_session(
        ROBOT,
        ROD,
        errors=random_errors(ROBOT, ROD, rng),
        fixture_W_mm=PAPER_FIXTURE_W_MM,
        T_base_W=cell.T_base_W,
        noise=SimulationNoise.paper(),
        seed=rng,
        configurations_rad=pool.q_rad,
        position_index=pool.position_index,
    )
    target = target_from_warning(0.30)  # 0.06 mm
    run = run_adaptive(
        design,
        pool,
        sess,
        target_mean_mm=target,
        budget=40,
        position_order=[0, 1, 2, 3, 4],
        noise=DeviceNoise(),
    )
    assert run.reason == "target reached"
    assert run.history[-1][1] <= target
    assert len(set(run.positions)) >= 3 and len(run.rows) < 40
    assert run.result is not None
    q = workspace_configurations(ROBOT, 100, np.random.default_rng(5), truth.tcp_mdh)
    err = registered_errors(fk_tcp(run.result.tcp_mdh, q), fk_tcp(truth.tcp_mdh, q))
    assert err.mean() <= target


def test_a_weighted_result_predicts_what_its_plan_predicted(
    cell: Cell, pool: Pool, design: TaskDesign
) -> None:
    idx = select(design, 20).index
    rng = np.random.default_rng([3, 21])
    sess, _ = simulate_session(
        ROBOT,
        ROD,
        errors=random_errors(ROBOT, ROD, rng),
        fixture_W_mm=PAPER_FIXTURE_W_MM,
        T_base_W=cell.T_base_W,
        noise=SimulationNoise.paper(),
        seed=rng,
        configurations_rad=pool.q_rad[idx],
        position_index=pool.position_index[idx],
    )
    res = calibrate(sess, noise=DeviceNoise().noise_model())
    task = TaskVolume.workspace(ROBOT.joint_limits_rad, MDH, 120, seed=3)
    from_result = res.predicted_accuracy(task)
    assert from_result is not None
    # same noise model, linearised at the solution instead of the nominal: a few per cent
    assert from_result.rms_mm == pytest.approx(design.rms_mm(idx), rel=0.15)
    doc = res.to_dict()
    assert doc["predicted_accuracy"]["covariance_from"].startswith("the noise model")
    assert doc["predicted_accuracy"]["p95_mm"] > doc["predicted_accuracy"]["mean_mm"] > 0
    assert load_result(doc).predicted_accuracy() is not None
