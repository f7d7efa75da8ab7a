"""What the tests of uploaded sessions (tracker, point constraints) arrange and count."""

from __future__ import annotations

import re
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.models import Cell, Fixture, MeasurementSession, ParameterVersion, Recalibration, Rod
from app.models import Robot as RobotRow
from app.recalibration import compute, uploaded
from app.robots import service as robots
from app.robots.schemas import RobotCreate
from tests.support import verdicts
from tests.support.world import FIXTURE_MM, World

_SOLVED: dict[bytes, Any] = {}


def solve_once(db: Session, recal_id: int) -> None:
    """The solve task's body (app/recalibration/tasks.py) on the test's connection; the pure
    step (seconds for a point-constraint session's cross-validation) is memoised by its
    inputs for the test process, so tests that upload the same session solve it once."""
    inputs = compute.solve_inputs(db, recal_id)
    assert isinstance(inputs, uploaded.Inputs)
    s = inputs.session
    key = b"".join(
        np.ascontiguousarray(a).tobytes()
        for a in (s.joints_rad, s.robot.mdh, inputs.before_mdh, inputs.T_base_W)
    )
    if key not in _SOLVED:
        _SOLVED[key] = compute.solve(inputs)
    compute.store_solution(db, inputs, _SOLVED[key])


def counts(db: Session) -> tuple[int, int, int]:
    """Sessions, recalibrations, versions: a refused upload stores none."""
    return tuple(  # type: ignore[return-value]
        db.scalar(select(func.count()).select_from(t))
        for t in (MeasurementSession, Recalibration, ParameterVersion)
    )


def activate_example(client: TestClient, world: World) -> dict[str, Any]:
    """v1: the example calibration of cell A, activated (the robot's version before)."""
    admin = world.auth("admin")
    _, result = verdicts.load_example()
    url = f"/api/v1/robots/{world.robots['A'].id}/parameter-versions"
    v = client.post(url, json={"result": result}, headers=admin)
    assert v.status_code == 201, v.text
    r = client.post(f"/api/v1/parameter-versions/{v.json()['id']}/activate", headers=admin)
    assert r.status_code == 200, r.text
    return dict(v.json())


def robot_of_document(db: Session, doc: dict[str, Any], name: str) -> RobotRow:
    """A new cell with the robot of an imported session ``doc`` (its model, flange table and
    limits), a rod and a fixture with its installed pose (the device frame the candidate
    carries); committed."""
    cell = Cell(name=f"cell-{name}")
    db.add(cell)
    db.flush()
    robot = robots.create_robot(
        db,
        RobotCreate(
            cell_id=cell.id,
            name=name,
            model=doc["robot"]["model"],
            nominal_mdh=doc["robot"]["mdh"],
            joint_limits_deg=doc["robot"]["joint_limits_deg"],
        ),
    )
    db.add(Rod(cell_id=cell.id, name="rod", l1_mm=125.0, l2_mm=500.0, gamma_deg=90.0))
    db.add(Fixture(cell_id=cell.id, name="plate", positions_mm=FIXTURE_MM, home_position=1,
                   base_origin_mm=[400.0, 0.0, 0.0], base_yaw_deg=0.0))  # fmt: skip
    db.commit()
    return robot


def assert_residual_rows(page: str, prefix: str, validation: dict[str, Any]) -> None:
    """The session page's rows (``prefix``-fit, -after, -before) show the validation's mean
    and max, mm, to the micrometre."""
    for row, key in (("fit", "residual"), ("after", "after"), ("before", "before")):
        tr = page.split(f'<tr id="{prefix}-{row}">', 1)[1].split("</tr>", 1)[0]
        want = [f"{validation[f'{key}_mean_mm']:.3f}", f"{validation[f'{key}_max_mm']:.3f}"]
        assert re.findall(r'<td class="num">([0-9.]+) mm</td>', tr) == want, row


def assert_recorded_verdict(
    verdict: dict[str, Any], validation: dict[str, Any], robot: Any
) -> None:
    """A passed verdict recorded on the validation, with the robot's levels and its numbers."""
    assert verdict["recorded"] and verdict["passed"] and verdict["basis"] == "validation"
    assert (verdict["warning_mm"], verdict["alarm_mm"]) == (
        robot.warning_level_mm,
        robot.alarm_level_mm,
    )
    assert verdict["after_max_mm"] == pytest.approx(validation["after_max_mm"])
    assert verdict["before_max_mm"] == pytest.approx(validation["before_max_mm"])
