"""Greedy choice of check targets sensitive to the drift parameters."""

from __future__ import annotations

import numpy as np
import pytest

from multical.kinematics.transforms import apply_T
from multical.measurement.errors import InputError
from multical.monitoring import CheckModel, check_o3_mm, select_check_targets
from multical.robots.presets import staubli_tx90
from multical.robots.rod import Rod
from multical.simulate import default_T_base_W, reach_datum


@pytest.fixture(scope="module")
def pool():
    robot, rod = staubli_tx90(), Rod(125.0, 500.0, 90.0)
    mdh = rod.tcp_mdh(robot.mdh)
    T = default_T_base_W()
    home = apply_T(T, np.zeros(3))
    q = reach_datum(robot, mdh, home, 60, np.random.default_rng(4), table_z_mm=home[2])
    return CheckModel(mdh, T), np.rad2deg(q)


def test_greedy_targets_beat_random_sets(pool):
    model, candidates = pool
    chosen = select_check_targets(model, candidates, 8)
    assert len(set(chosen.index.tolist())) == 8
    assert chosen.o3_mm == pytest.approx(check_o3_mm(model, chosen.joints_deg))
    rng = np.random.default_rng(0)
    random_o3 = [
        check_o3_mm(model, candidates[rng.choice(len(candidates), 8, replace=False)])
        for _ in range(200)
    ]
    assert chosen.o3_mm > np.percentile(random_o3, 90)
    assert chosen.o3_mm > 0  # every drift direction seen: the 7 drift parameters fit


def test_choice_is_checked(pool):
    model, candidates = pool
    with pytest.raises(InputError, match="k: is 1"):
        select_check_targets(model, candidates, 1)
    with pytest.raises(InputError, match="drift_parameters"):
        select_check_targets(CheckModel(model.tcp_mdh, model.T_base_W, ("theta9",)), candidates, 4)
