"""A target's path (the gateway contract's via_joints_deg / approach_joints_deg): the virtual
cell moves along it and refuses a joint move that would collide with its true cell, as a
controller's collision monitor would stop the robot (a service recalibration of a
UR moved straight where its plan went via home)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from multical.cell import CellConfig
from multical.cell.jobs import NO_PATH, TargetFailed, TargetPath
from multical.cell.truth import SimulatedCell
from multical.planning.collision import Cell
from multical.planning.pool import generate_pool
from multical.planning.routing import first_blocked_move, via_home


def _deg(q_rad: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in np.rad2deg(q_rad))


@pytest.fixture(scope="module")
def blocked_pair() -> tuple[SimulatedCell, Any, Any, Any, Any]:
    """A cell and two pool configurations at position 1 (targets, approach points) whose
    direct joint move between the approach points collides with the true cell."""
    sim = SimulatedCell(CellConfig(seed=3, sensor_sd_mm=0.0))
    p = sim.physics
    pool = generate_pool(p.robot, p.rod, Cell(p.T_base_W, p.fixture_W_mm), positions=[0])
    qa = pool.q_retreat_rad
    tcp = p.truth_tcp_mdh(0.0)
    for i in range(len(qa)):
        for j in range(i + 1, len(qa), 7):
            if first_blocked_move(tcp, p.rod, sim.true_cell, [qa[i], qa[j]], 0) is not None:
                return sim, pool.q_rad[i], qa[i], pool.q_rad[j], qa[j]
    raise AssertionError("no pool pair at position 1 collides on a direct move")


def test_a_planned_path_is_moved_and_a_colliding_move_is_refused(
    blocked_pair: tuple[SimulatedCell, Any, Any, Any, Any],
) -> None:
    sim, qa, a_approach, qb, b_approach = blocked_pair
    first = TargetPath((), _deg(a_approach), from_home=True)
    assert sim.reading(1, np.rad2deg(qa), 1, "calibration", first).target_id == 1
    direct = TargetPath((), _deg(b_approach))
    with pytest.raises(TargetFailed, match="would collide with the device at position 1"):
        sim.reading(2, np.rad2deg(qb), 1, "calibration", direct)
    assert sim.moves_refused == 1 and sim.readings_measured == 1  # refused before measuring
    # the robot stayed at a's approach point: the same target, routed via home, is measured
    around = TargetPath((_deg(sim.home_rad),), _deg(b_approach))
    assert sim.reading(2, np.rad2deg(qb), 1, "calibration", around).target_id == 2
    assert sim.moves_refused == 1 and sim.readings_measured == 2


def test_the_plans_via_home_is_what_the_cell_needs(
    blocked_pair: tuple[SimulatedCell, Any, Any, Any, Any],
) -> None:
    """The planner's routing (nominal model, 10 mm margin) sends a move via home wherever the
    true cell (0 mm) would collide."""
    sim, _, a_approach, _, b_approach = blocked_pair
    p = sim.physics
    cell = Cell(p.T_base_W, p.fixture_W_mm).for_robot(p.robot)
    mask = via_home(p.nominal_tcp_mdh, p.rod, cell, [a_approach, b_approach], [0, 0])
    assert mask.tolist() == [False, True]


def test_a_target_without_a_path_is_moved_to_unchecked() -> None:
    """A hand-made job's target (no path offered) is moved to as told: its author vouches
    for the move; the cell counts it."""
    sim = SimulatedCell(CellConfig(seed=3))
    q = np.rad2deg(sim.home_rad) + np.array([0.0, 20.0, 60.0, 0.0, 30.0, 0.0])
    with pytest.raises(TargetFailed, match="outside"):  # far from the device: moved, read
        sim.reading(1, q, 1, "check", NO_PATH)
    assert (sim.unchecked_moves, sim.moves_refused) == (1, 0)


def test_an_offered_target_becomes_its_path() -> None:
    offered = {"target_id": 4, "joints_deg": [0.0] * 6, "via_joints_deg": [[1.0] * 6],
               "approach_joints_deg": [2.0] * 6}  # fmt: skip
    assert TargetPath.of(offered, from_home=True) == TargetPath(
        ((1.0,) * 6,), (2.0,) * 6, from_home=True
    )
    assert TargetPath.of({"target_id": 4, "joints_deg": [0.0] * 6}) == NO_PATH
