"""Closed-form + refined IK of the TX90: every branch round-trips FK to 1e-9 mm."""

from __future__ import annotations

import numpy as np
import pytest

from multical.kinematics.mdh import fk_pose
from multical.kinematics.transforms import log_so3
from multical.planning.ik import (
    BRANCH_FLAGS,
    branch_flags,
    branch_index,
    check_structure,
    pose_jacobian,
    solve_ik,
)
from multical.robots import Rod, staubli_tx90

ROBOT = staubli_tx90()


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


@pytest.mark.parametrize("calibrated", [False, True], ids=["nominal", "calibrated-beta"])
@pytest.mark.parametrize("rod", [Rod(125, 500, 90), Rod(0, 0, 90), Rod(200, 200, 135)])
def test_every_branch_round_trips_fk(calibrated: bool, rod: Rod) -> None:
    mdh = rod.tcp_mdh(ROBOT.mdh)
    if calibrated:
        mdh = _calibrated(mdh, 3)
        assert np.abs(mdh[:, 4]).max() > 1e-4  # beta != 0: the closed form alone cannot be exact
    q = _random_q(1500, 7)
    q = q[_well_conditioned(mdh, q)]
    T = fk_pose(mdh, q)
    sol = solve_ik(mdh, T)
    # Every reachable branch reproduces the target pose.
    assert sol.reachable.sum() > 6 * len(q)
    for b in range(8):
        ok = sol.reachable[:, b]
        assert ok.sum() > len(q) // 2, f"branch {b} {BRANCH_FLAGS[b]} rarely reachable"
        Tb = fk_pose(mdh, sol.q_rad[ok, b])
        assert np.abs(Tb[:, :3, 3] - T[ok, :3, 3]).max() < 1e-9
        rot = log_so3(np.swapaxes(Tb[:, :3, :3], 1, 2) @ T[ok, :3, :3])
        assert np.linalg.norm(rot, axis=1).max() < 1e-9
        # ... and it is the branch it claims to be.
        assert np.all(branch_index(branch_flags(mdh, sol.q_rad[ok, b])) == b)
    # The configuration we started from is among the solutions, on its own branch.
    own = branch_index(branch_flags(mdh, q))
    q_own = sol.q_rad[np.arange(len(q)), own]
    diff = np.angle(np.exp(1j * (q_own - q)))
    assert np.abs(diff).max() < 1e-7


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


def test_unreachable_target_has_no_branch() -> None:
    mdh = Rod(125, 500, 90).tcp_mdh(ROBOT.mdh)
    T = np.eye(4)[None].copy()
    T[0, :3, 3] = [3000.0, 0.0, 0.0]
    assert not solve_ik(mdh, T).reachable.any()


def test_other_structures_are_refused_with_a_reason() -> None:
    mdh = ROBOT.mdh.copy()
    mdh[3, 3] = 0.0  # alpha4 = 0: no spherical wrist of this kind
    with pytest.raises(ValueError, match="spherical wrist"):
        check_structure(mdh)
