"""The greedy D-optimal stand-in for DETMAX: better determinants than random, valid plans."""

from __future__ import annotations

import numpy as np

from multical.kinematics.mdh import fk_tcp
from multical.kinematics.transforms import apply_T
from multical.robots import Rod, staubli_tx90
from multical.simulate import PAPER_FIXTURE_W_MM, default_T_base_W
from multical.simulate.selection import design_jacobian, greedy_d_optimal, multical_plan

ROBOT = staubli_tx90()
MDH = Rod(125.0, 500.0, 90.0).tcp_mdh(ROBOT.mdh)


def _logdet(J: np.ndarray) -> float:
    A = np.einsum("nij,nik->jk", J, J)
    return float(np.linalg.slogdet(A)[1])


def test_greedy_beats_random_subsets_and_plans_reach_their_datums():
    T = default_T_base_W()
    rng = np.random.default_rng(0)
    q, pos = multical_plan(ROBOT, MDH, PAPER_FIXTURE_W_MM, T, 30, rng, pool_per_position=20)
    assert q.shape == (30, 6) and set(pos.tolist()) <= set(range(5))
    np.testing.assert_allclose(fk_tcp(MDH, q), apply_T(T, PAPER_FIXTURE_W_MM[pos]), atol=1e-6)
    # Against random 30-subsets of the same kind of pool, the greedy choice has a larger det.
    pool_q, pool_pos = multical_plan(
        ROBOT, MDH, PAPER_FIXTURE_W_MM, T, 100, np.random.default_rng(1), pool_per_position=20
    )
    w = apply_T(T, PAPER_FIXTURE_W_MM[pool_pos]) - T[:3, 3]
    J = design_jacobian(MDH, pool_q, w)
    best = _logdet(J[greedy_d_optimal(J, 30)])
    randoms = [_logdet(J[rng.choice(100, 30, replace=False)]) for _ in range(20)]
    assert best > max(randoms)
