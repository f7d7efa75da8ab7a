"""IK of any 6R (multical.planning.ik6r): every solution of every preset reproduces its target
to 1e-9 mm on every branch; the configuration the target came from is among them; the closed
form and the general solver find the same branches on spherical wrists; calibrated tables
(small betas and offsets) are solved exactly by the closed form's refinement."""

from __future__ import annotations

import numpy as np
import pytest

from multical.kinematics.mdh import fk_pose
from multical.planning import ik6r
from multical.robots.presets import PRESETS, preset

SPHERICAL = [
    "staubli_tx90",
    "staubli_tx2_90",
    "kuka_kr16",
    "abb_irb2600",
    "fanuc_m20ia",
    "yaskawa_gp25",
]


def _targets(name: str, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r = preset(name)
    q = np.random.default_rng(seed).uniform(
        r.joint_limits_rad[:, 0], r.joint_limits_rad[:, 1], (n, 6)
    )
    return r.mdh, q, fk_pose(r.mdh, q)


def _contains(b: ik6r.Branches, i: int, q: np.ndarray) -> bool:
    sols = b.q_rad[i, : b.count[i]]
    return bool(np.any(np.abs(ik6r._wrap(sols - q)).max(axis=1) < 1e-6))


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_branch_reproduces_its_target(name: str) -> None:
    m, q, T = _targets(name, 12)
    b = ik6r.solve(m, T)
    dp, dr = ik6r.fk_check(m, T, b)
    assert dp < 1e-9 and dr < 1e-9
    assert all(_contains(b, i, q[i]) for i in range(len(q)))
    assert b.count.max() == 8
    for i in range(len(q)):  # distinct solutions have distinct configuration flags
        br = b.branch[i, : b.count[i]]
        assert len(set(br.tolist())) == b.count[i]


def test_structure_is_read_from_the_axes() -> None:
    for name in SPHERICAL:
        assert ik6r.structure(preset(name).mdh).spherical, name
    for name in ("ur5e", "ur10e"):
        st = ik6r.structure(preset(name).mdh)
        assert st.arm and not st.spherical and st.axis4_parallel
    with pytest.raises(ValueError, match="no closed form"):
        ik6r.solve_closed_form(preset("ur5e").mdh, np.eye(4)[None])


@pytest.mark.parametrize("name", SPHERICAL)
def test_closed_form_and_general_solver_agree(name: str) -> None:
    m, _, T = _targets(name, 6, seed=5)
    closed = ik6r.solve_closed_form(m, T)
    general = ik6r.solve_general(m, T)
    for i in range(len(T)):
        assert closed.count[i] == general.count[i]
        assert set(closed.branch[i, : closed.count[i]]) == set(
            general.branch[i, : general.count[i]]
        )
        for q in closed.q_rad[i, : closed.count[i]]:
            assert _contains(general, i, q)


@pytest.mark.parametrize("name", ["staubli_tx90", "kuka_kr16", "abb_irb2600"])
def test_closed_form_solves_a_calibrated_table(name: str) -> None:
    r = preset(name)
    rng = np.random.default_rng(7)
    err = rng.normal(0, 1, r.mdh.shape) * np.array([2e-3, 0.3, 0.3, 2e-3, 2e-3])
    m = r.mdh + err  # small offsets and a beta on every link, as a calibration gives
    q = rng.uniform(r.joint_limits_rad[:, 0], r.joint_limits_rad[:, 1], (10, 6))
    T = fk_pose(m, q)
    b = ik6r.solve_closed_form(m, T)
    dp, dr = ik6r.fk_check(m, T, b)
    assert dp < 1e-9 and dr < 1e-9
    assert all(_contains(b, i, q[i]) for i in range(len(q)))
