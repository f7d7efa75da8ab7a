"""One IK for every 6R (multical.planning.ik): every solution of every preset and branch
reproduces its target to 1e-9 mm; the configuration a target came from is among them, on its
own branch; the closed forms (spherical wrist, parallel UR wrist) find the same branches as the
general solver; calibrated tables are solved exactly; joint limits and whole turns; the TX90's
configuration flags are the controller's."""

from __future__ import annotations

import numpy as np
import pytest

from multical.kinematics.mdh import chain, fk_pose
from multical.kinematics.transforms import log_so3
from multical.planning import ik
from multical.planning.ik import (
    BRANCH_FLAGS,
    branch_of,
    configuration_flags,
    pose_jacobian,
    solve_ik,
)
from multical.robots import Rod, staubli_tx90
from multical.robots.presets import PRESETS, preset

ROBOT = staubli_tx90()
SPHERICAL = [
    "staubli_tx90",
    "staubli_tx2_90",
    "kuka_kr16",
    "abb_irb2600",
    "fanuc_m20ia",
    "yaskawa_gp25",
]
PARALLEL = ["ur5e", "ur10e"]


def _well_conditioned(mdh: np.ndarray, q: np.ndarray, ratio: float = 0.02) -> np.ndarray:
    _, J = pose_jacobian(mdh, q)
    J[:, 3:] *= 1000.0
    s = np.linalg.svd(J, compute_uv=False)
    return s[:, -1] / s[:, 0] > ratio


def _random_q(n: int, seed: int) -> np.ndarray:
    lo, hi = ROBOT.joint_limits_rad.T
    rng = np.random.default_rng(seed)
    return rng.uniform(np.maximum(lo, -np.pi), np.minimum(hi, np.pi), (n, 6))


def _calibrated(mdh: np.ndarray, seed: int) -> np.ndarray:
    """A calibrated-looking table: ~0.5 mm and ~0.1 deg errors on every entry, beta included."""
    rng = np.random.default_rng(seed)
    e = rng.normal(0.0, 0.5, (6, 5))
    e[:, [0, 3, 4]] = rng.normal(0.0, np.deg2rad(0.1), (6, 3))
    return mdh + e


def _targets(name: str, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r = preset(name)
    q = np.random.default_rng(seed).uniform(
        r.joint_limits_rad[:, 0], r.joint_limits_rad[:, 1], (n, 6)
    )
    return r.mdh, q, fk_pose(r.mdh, q)


def _contains(b: ik.Branches, i: int, q: np.ndarray) -> bool:
    sols = b.q_rad[i, : b.count[i]]
    return bool(np.any(np.abs(ik._wrap(sols - q)).max(axis=1) < 1e-6))


def _fk_errors(mdh: np.ndarray, q: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    Tq = fk_pose(mdh, q)
    dp = np.linalg.norm(Tq[:, :3, 3] - T[:, :3, 3], axis=1)
    dr = np.linalg.norm(log_so3(np.swapaxes(Tq[:, :3, :3], 1, 2) @ T[:, :3, :3]), axis=1)
    return float(dp.max()), float(dr.max())


@pytest.mark.parametrize("calibrated", [False, True], ids=["nominal", "calibrated-beta"])
@pytest.mark.parametrize("rod", [Rod(125, 500, 90), Rod(0, 0, 90), Rod(200, 200, 135)])
def test_every_tx90_branch_round_trips_fk(calibrated: bool, rod: Rod) -> None:
    mdh = rod.tcp_mdh(ROBOT.mdh)
    if calibrated:
        mdh = _calibrated(mdh, 3)
        assert np.abs(mdh[:, 4]).max() > 1e-4  # beta != 0: the closed form alone cannot be exact
    q = _random_q(1500, 7)
    q = q[_well_conditioned(mdh, q)]
    T = fk_pose(mdh, q)
    sol = solve_ik(mdh, T)
    assert sol.reachable.sum() > 6 * len(q)
    for b in range(8):
        ok = sol.reachable[:, b]
        assert ok.sum() > len(q) // 2, f"branch {b} {BRANCH_FLAGS[b]} rarely reachable"
        dp, dr = _fk_errors(mdh, sol.q_rad[ok, b], T[ok])
        assert dp < 1e-9 and dr < 1e-9
        # ... and it is the branch it claims to be.
        assert np.all(branch_of(configuration_flags(mdh, sol.q_rad[ok, b])) == b)
    # The configuration we started from is among the solutions, on its own branch.
    own = branch_of(configuration_flags(mdh, q))
    q_own = sol.q_rad[np.arange(len(q)), own]
    assert np.abs(ik._wrap(q_own - q)).max() < 1e-7


def test_tx90_flags_are_the_controllers() -> None:
    """Shoulder: the wrist centre along frame 1's x axis (Staubli righty > 0); elbow: the sign
    of the elbow angle; wrist: the sign of sin(q5), on the TX90's own table."""
    m = ROBOT.mdh
    q = _random_q(400, 2)
    fr = chain(m, q).frames
    w = fr[4, :, :, 3].T  # wrist centre
    th = m[:, 0]
    r = w[:, 0] * np.cos(q[:, 0] + th[0]) + w[:, 1] * np.sin(q[:, 0] + th[0])
    elbow = np.sin(q[:, 2] + th[2] + np.arctan2(-m[3, 1], m[2, 2]))
    expected = np.sign(np.column_stack([r, elbow, np.sin(q[:, 4] + th[4])])).astype(int)
    assert np.array_equal(configuration_flags(m, q), expected)


def test_kr16_shoulder_flag_is_the_basic_area() -> None:
    """KUKA: the wrist root point in front of axis 1 (x of the A1 frame > 0) is +1."""
    r = preset("kuka_kr16")
    q = np.random.default_rng(4).uniform(
        r.joint_limits_rad[:, 0], r.joint_limits_rad[:, 1], (300, 6)
    )
    w = chain(r.mdh, q).frames[4, :, :, 3].T
    x_a1 = w[:, 0] * np.cos(q[:, 0]) + w[:, 1] * np.sin(q[:, 0])
    assert np.array_equal(configuration_flags(r.mdh, q)[:, 0], np.sign(x_a1).astype(int))


def test_eight_distinct_solutions_for_one_pose() -> None:
    mdh = Rod(125, 500, 90).tcp_mdh(ROBOT.mdh)
    q = np.deg2rad([[10.0, 20.0, 60.0, 30.0, 50.0, -40.0]])
    sol = solve_ik(mdh, fk_pose(mdh, q))
    assert sol.reachable.all()
    qs = sol.q_rad[0]
    d = np.abs(np.angle(np.exp(1j * (qs[:, None] - qs[None]))).sum(-1))
    assert np.all(d[~np.eye(8, dtype=bool)] > 1e-3)


def test_joint_limits_mark_branches() -> None:
    mdh = Rod(125, 500, 90).tcp_mdh(ROBOT.mdh)
    q = _random_q(300, 11)
    sol = solve_ik(mdh, fk_pose(mdh, q), joint_limits_rad=ROBOT.joint_limits_rad)
    flat = sol.q_rad.reshape(-1, 6)
    ok = sol.reachable.ravel()
    expected = np.zeros(len(flat), dtype=bool)
    expected[ok] = ROBOT.within_limits(flat[ok])
    assert np.array_equal(sol.within_limits.ravel(), expected)
    assert 0 < expected.sum() < ok.sum()  # the TX90's limits exclude some branches
    # every joint is wrapped, joint 2 included (-310 deg is joint 2's 50 deg, inside)
    assert np.all(np.abs(flat[ok]) <= np.pi)


def test_unreachable_target_has_no_branch() -> None:
    mdh = Rod(125, 500, 90).tcp_mdh(ROBOT.mdh)
    T = np.eye(4)[None].copy()
    T[0, :3, 3] = [3000.0, 0.0, 0.0]
    assert not solve_ik(mdh, T).reachable.any()
    T[0, :3, 3] = [1000.0, 0.0, 0.0]
    assert not solve_ik(preset("ur5e").mdh, T).reachable.any()


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_branch_of_every_preset_reproduces_its_target(name: str) -> None:
    m, q, T = _targets(name, 12)
    b = ik.solve(m, T)
    dp, dr = ik.fk_check(m, T, b)
    assert dp < 1e-9 and dr < 1e-9
    assert all(_contains(b, i, q[i]) for i in range(len(q)))
    assert b.count.max() == 8
    for i in range(len(q)):  # distinct solutions have distinct configuration flags
        br = b.branch[i, : b.count[i]]
        assert len(set(br.tolist())) == b.count[i]
    slots = solve_ik(m, T)  # the slots hold the same solutions
    assert slots.reachable.sum() == b.count.sum()
    own = branch_of(configuration_flags(m, q))
    assert np.abs(ik._wrap(slots.q_rad[np.arange(len(q)), own] - q)).max() < 1e-7


def test_structure_is_read_from_the_axes() -> None:
    for name in SPHERICAL:
        st = ik.structure(preset(name).mdh)
        assert st.closed_form == "spherical", name
    for name in PARALLEL:
        st = ik.structure(preset(name).mdh)
        assert st.arm and st.axis4_parallel and not st.spherical
        assert st.closed_form == "parallel", name
    # Move axis 6 off axis 5 (a5 = 80 mm): neither closed form applies; the general solver does.
    m = preset("ur5e").mdh.copy()
    m[4, 2] = 80.0
    assert ik.structure(m).closed_form is None
    with pytest.raises(ValueError, match="no closed form"):
        ik.solve_closed_form(m, np.eye(4)[None])
    q = np.deg2rad([[20.0, -60.0, 80.0, -40.0, 70.0, 30.0]])
    T = fk_pose(m, q)
    b = ik.solve(m, T)
    assert _contains(b, 0, q[0])
    assert max(ik.fk_check(m, T, b)) < 1e-9


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_closed_form_and_general_solver_agree(name: str) -> None:
    m, _, T = _targets(name, 8, seed=5)
    closed = ik.solve_closed_form(m, T)
    general = ik.solve_general(m, T)
    for i in range(len(T)):
        assert closed.count[i] == general.count[i]
        assert set(closed.branch[i, : closed.count[i]]) == set(
            general.branch[i, : general.count[i]]
        )
        for q in closed.q_rad[i, : closed.count[i]]:
            assert _contains(general, i, q)


@pytest.mark.parametrize("name", ["staubli_tx90", "kuka_kr16", "abb_irb2600", *PARALLEL])
def test_closed_form_solves_a_calibrated_table(name: str) -> None:
    r = preset(name)
    rng = np.random.default_rng(7)
    err = rng.normal(0, 1, r.mdh.shape) * np.array([2e-3, 0.3, 0.3, 2e-3, 2e-3])
    m = Rod(125, 500, 90).tcp_mdh(r.mdh + err)  # small offsets and betas, as calibrations give
    assert ik.structure(m).closed_form is not None
    q = rng.uniform(r.joint_limits_rad[:, 0], r.joint_limits_rad[:, 1], (60, 6))
    q = q[_well_conditioned(m, q)]
    T = fk_pose(m, q)
    b = ik.solve_closed_form(m, T)
    dp, dr = ik.fk_check(m, T, b)
    assert dp < 1e-9 and dr < 1e-9
    assert all(_contains(b, i, q[i]) for i in range(len(q)))


def test_whole_turns_inside_the_limits() -> None:
    ur = preset("ur5e")  # +-360 deg on every joint: every joint has two copies
    q = np.deg2rad([10.0, -100.0, 80.0, -30.0, 60.0, 170.0])
    v = ik.turn_variants(q, ur.joint_limits_rad)
    assert len(v) == 2**6
    assert np.all(ur.within_limits(v))
    assert np.allclose(fk_pose(ur.mdh, v), fk_pose(ur.mdh, q[None]), atol=1e-9)
    # TX90: J4 and J6 +-270 deg; q4 = 100 deg has a copy at -260, q6 = 0 none
    q = np.deg2rad([0.0, 20.0, 60.0, 100.0, 50.0, 0.0])
    v = np.rad2deg(ik.turn_variants(q, ROBOT.joint_limits_rad))
    assert sorted(v[:, 3].round(9).tolist()) == [-260.0, 100.0] and np.all(v[:, 5] == 0.0)
    seed = np.deg2rad([0.0, 0.0, 0.0, -250.0, 0.0, 10.0])
    near = np.rad2deg(ik.nearest_turn(q, seed, ROBOT.joint_limits_rad))
    assert near[3] == pytest.approx(-260.0) and near[5] == pytest.approx(0.0)
    # a slot outside its limits but with a copy inside holds the copy
    lim = ROBOT.joint_limits_rad.copy()
    lim[5] = np.deg2rad([0.0, 360.0])
    mdh = Rod(125, 500, 90).tcp_mdh(ROBOT.mdh)
    q = np.deg2rad([[10.0, 20.0, 60.0, 30.0, 50.0, -40.0]])
    sol = solve_ik(mdh, fk_pose(mdh, q), joint_limits_rad=lim)
    own = branch_of(configuration_flags(mdh, q))[0]
    assert sol.within_limits[0, own]
    assert np.rad2deg(sol.q_rad[0, own, 5]) == pytest.approx(320.0)
    assert np.all(sol.q_rad[sol.within_limits][:, 5] >= 0.0)


def test_refine_of_a_batch_is_refine_of_each_start() -> None:
    """refine stops iterating the starts that converged: a batch mixing converging starts
    with ones that never converge gives each start what refining it alone gives."""
    mdh = _calibrated(Rod(125, 500, 90).tcp_mdh(preset("ur5e").mdh), 3)
    q_true = np.random.default_rng(6).uniform(-np.pi, np.pi, (12, 6))
    T = fk_pose(mdh, q_true)
    start = q_true + np.random.default_rng(7).normal(0.0, 0.02, q_true.shape)
    start[::3] = np.random.default_rng(8).uniform(-np.pi, np.pi, (4, 6))  # far off
    T[1, :3, 3] += 1e4  # out of reach: never converges
    q, dp, _ = ik.refine(mdh, T, start)
    assert (dp[1:] <= 1e-9).sum() >= 6 and dp[1] > 1.0
    for i in range(len(T)):
        qi, dpi, _ = ik.refine(mdh, T[i : i + 1], start[i : i + 1])
        np.testing.assert_allclose(q[i], qi[0], rtol=0, atol=1e-12)
        assert abs(dp[i] - dpi[0]) <= 1e-12 + 1e-9 * dp[i]


@pytest.mark.parametrize("name", ["staubli_tx90", "kuka_kr16", "abb_irb2600"])
def test_near_the_wrist_singularity_no_solution_is_lost(name: str) -> None:
    # A5 within 0.02 deg of 0: both wrist candidates of a shoulder and elbow used to refine
    # to one solution (Newton steps across the table's singularity) and the other was lost;
    # the closed form must find every solution a 400-start search finds
    r = preset(name)
    m = _calibrated(r.mdh, seed=11)
    q = np.deg2rad([[20.0, -60.0, 80.0, 30.0, a5, -40.0] for a5 in (0.02, 0.005, -0.01)])
    T = fk_pose(m, q)
    b = ik.solve_closed_form(m, T)
    general = ik.solve_general(m, T, seeds=400)
    for i in range(len(q)):
        assert _contains(b, i, q[i])
        for sol in general.q_rad[i, : general.count[i]]:  # every solution the search finds
            assert _contains(b, i, sol), np.rad2deg(sol)
