"""The library's objects for a cell's stored rows: robot, rod, planning cell, check model.

Rows keep the interchange units (mm, degrees); the library works in mm and radians.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import object_session

from app.errors import ProblemError
from app.models import Fixture, ParameterVersion, Robot, RobotModel, Rod
from multical.identify.result import load_result
from multical.kinematics.mdh import mdh_from_rows
from multical.monitoring.check import CheckModel
from multical.planning.collision import Cell as PlanningCell
from multical.planning.plan import fixture_pose
from multical.robots.files import robot_from_dict
from multical.robots.model import Robot as LibraryRobot
from multical.robots.rod import Rod as LibraryRod

Array = NDArray[np.float64]


def library_robot(robot: Robot, mdh_rows: list[dict[str, Any]] | None = None) -> LibraryRobot:
    """The robot's flange model (nominal, or ``mdh_rows`` e.g. a calibrated version's), with
    its stored model's speeds, reach, collision radii and fixed frames when it has one; the
    rows and joint limits are always the robot's own."""

    rows = mdh_rows or robot.nominal_mdh
    limits = np.asarray(robot.joint_limits_deg, float)
    db = object_session(robot)
    stored = (
        db.get(RobotModel, robot.robot_model_id)
        if db is not None and robot.robot_model_id is not None
        else None
    )
    if stored is None:
        return LibraryRobot.from_rows(robot.model, rows, limits)
    lib = robot_from_dict(stored.description)
    return replace(
        lib, model=robot.model, mdh=mdh_from_rows(rows), joint_limits_rad=np.deg2rad(limits)
    )


def library_rod(rod: Rod) -> LibraryRod:

    return LibraryRod(rod.l1_mm, rod.l2_mm, rod.gamma_deg)


def version_T_base_W(version: ParameterVersion) -> Array:
    return np.asarray(version.result["T_base_W"], dtype=float).reshape(4, 4)


def fixture_T_base_W(fixture: Fixture) -> Array | None:
    """The installed pose (``base_origin_mm``, ``base_yaw_deg``), if the operator gave it."""
    if fixture.base_origin_mm is None:
        return None

    return fixture_pose(np.asarray(fixture.base_origin_mm, float), float(fixture.base_yaw_deg or 0))


def best_T_base_W(fixture: Fixture, active: ParameterVersion | None) -> Array:
    """The identified pose of the active version, else the installed pose of the fixture."""
    if active is not None:
        return version_T_base_W(active)
    T = fixture_T_base_W(fixture)
    if T is None:
        raise ProblemError(
            409,
            f"fixture {fixture.id}: the device pose in the robot base is unknown (no active "
            "parameter version); set the fixture's base_origin_mm and base_yaw_deg",
            field="fixture.base_origin_mm",
        )
    return T


def planning_cell(fixture: Fixture, T_base_W: Array) -> PlanningCell:

    return PlanningCell(T_base_W, np.asarray(fixture.positions_mm, dtype=float))


def check_model(version: ParameterVersion) -> CheckModel:
    """The calibrated TCP model and device pose of a version (drift parameters: defaults)."""

    return CheckModel.from_result(load_result(version.result))
