"""Planning for robots other than the TX90 (issue 18 item 4): the pool, DETMAX and the ordered
path for a KUKA KR 16 (spherical wrist: closed form) and a UR5e (general IK solver): every
planned configuration puts the ball on its datum within the limits, none collides (static
check), and DETMAX identifies the simulated robot better than random selection."""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np
import pytest

from multical.cli.plan import default_fixture
from multical.identify.calibrate import calibrate
from multical.kinematics.mdh import fk_tcp
from multical.planning.collision import Cell, collision_free
from multical.planning.design import design_rows
from multical.planning.detmax import detmax, random_selection
from multical.planning.plan import make_plan
from multical.planning.pool import generate_pool
from multical.robots.presets import preset
from multical.robots.rod import Rod
from multical.simulate.session import (
    PAPER_FIXTURE_W_MM,
    SimulationNoise,
    random_errors,
    simulate_session,
    simulate_validation,
)
from multical.validation import accuracy

ROD = Rod(125, 500, 90)
# a coarser grid than the default (15 / 30 deg) keeps the general solver's pool quick
GRID: dict[str, dict[str, Any]] = {
    "kuka_kr16": {},
    "ur5e": {"latitude_step_deg": 30.0, "roll_step_deg": 60.0},
}


@cache
def _setup(name: str):
    robot = preset(name)
    cell = Cell(default_fixture(robot), PAPER_FIXTURE_W_MM)
    pool = generate_pool(robot, ROD, cell, **GRID[name])
    return robot, cell, pool


@pytest.mark.parametrize("name", sorted(GRID))
def test_plan_is_executable(name: str) -> None:
    robot, cell, pool = _setup(name)
    assert len(pool) >= 60
    plan = make_plan(robot, ROD, cell, 30, pool=pool, restarts=2)
    tcp = ROD.tcp_mdh(robot.mdh)
    datums = np.array([cell.datum_base_mm(j) for j in plan.position_index])
    assert np.abs(fk_tcp(tcp, plan.q_rad) - datums).max() < 1e-6
    assert robot.within_limits(plan.q_rad).all()
    assert collision_free(tcp, ROD, plan.q_rad, plan.position_index, cell).all()
    # moves colliding even via home are counted in plan.schedule.blocked_moves, not yet
    # avoided for these robots (docs/models.md): not asserted here


@pytest.mark.parametrize(
    "name",
    # the UR5e needs the default grid (its coarse test grid does not show it): slow, ~3 min
    ["kuka_kr16", pytest.param("ur5e_default_grid", marks=pytest.mark.slow)],
)
def test_detmax_beats_random_selection_on_the_simulated_robot(name: str) -> None:
    if name == "ur5e_default_grid":
        robot = preset("ur5e")
        cell = Cell(default_fixture(robot), PAPER_FIXTURE_W_MM)
        pool = generate_pool(robot, ROD, cell)
    else:
        robot, cell, pool = _setup(name)
    G = design_rows(ROD.tcp_mdh(robot.mdh), pool.q_rad, cell.T_base_W)
    planned = detmax(G, 30, restarts=2).index
    errs: dict[str, list[float]] = {"plan": [], "random": []}
    for s in range(6):
        e = random_errors(robot, ROD, np.random.default_rng(500 + s))
        rand = random_selection(G, 30, np.random.default_rng(s)).index
        for key, idx in (("plan", planned), ("random", rand)):
            session, truth = simulate_session(
                robot,
                ROD,
                errors=e,
                T_base_W=cell.T_base_W,
                configurations_rad=pool.q_rad[idx],
                position_index=pool.position_index[idx],
                noise=SimulationNoise.paper(),
                seed=700 + s,
            )
            q, p = simulate_validation(truth, robot, 100, noise_mm=0.0, seed=900 + s)
            errs[key].append(accuracy(fk_tcp(calibrate(session).tcp_mdh, q), p).mean_mm)
    assert np.median(errs["plan"]) < np.median(errs["random"]), errs
