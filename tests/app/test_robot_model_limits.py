"""Numbers in robot descriptions and the operator routes' bodies: a URDF attribute that is no
number, NaN, infinite or absurd (1e308), a robot file or robot with NaN or infinite limits,
speeds or rows, a fixture or rod of NaN: each a 422 naming the field (and the joint) and
the fix, the same on SQLite and PostgreSQL (the conftest's backends), and nothing stored.
Bodies are sent as Python's json writes them (``NaN``, ``Infinity``), which the service's
JSON parser reads as floats."""

from __future__ import annotations

import json
from typing import Any

import httpx
import pytest
from apphelp import assert_problem
from appworld import World
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlalchemy.orm import Session
from urdfdocs import BAD_NUMBERS, with_attribute

from app.models import RobotModel
from multical.cli.robot import robot_urdf
from multical.robots.presets import preset

URL = "/api/v1/robot-models"


def _count(db: Session) -> int:
    return int(db.scalar(select(func.count()).select_from(RobotModel)) or 0)


def post(client: TestClient, url: str, body: Any, headers: dict[str, str]) -> httpx.Response:
    """POST ``body`` as Python's json writes it: NaN and Infinity as bare words."""
    text = json.dumps(body)  # allow_nan: the default
    return client.post(url, content=text, headers={**headers, "Content-Type": "application/json"})


@pytest.mark.parametrize(("element", "attribute", "value", "words"), BAD_NUMBERS)
def test_a_urdf_joints_bad_number_is_a_422_naming_joint_and_attribute(
    client: TestClient, world: World, db: Session, element: str, attribute: str, value: str,
    words: str,
) -> None:  # fmt: skip
    before = _count(db)
    urdf = with_attribute(robot_urdf(preset("ur5e")), "joint_2", element, attribute, value)
    answer = client.post(URL, json={"name": "bad", "urdf": urdf}, headers=world.auth("operator"))
    problem = assert_problem(answer, 422, "body.urdf")
    assert problem["detail"].startswith(f"joint 'joint_2': {words}"), problem
    assert _count(db) == before
