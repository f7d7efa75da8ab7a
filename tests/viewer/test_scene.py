"""What the 3D view draws, from the database up: ``app.viewer.data.load`` on a seeded SQLite
file (built by the migrations), drawn by ``app.viewer.draw`` onto a real viser scene, read
back through the viewer's own scene description (the ``Registry`` that
``GET /api/v1/viewer/scene`` reports). No browser: tests/dashboard/test_viewer.py has the
pixels."""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest
import viser
from sqlalchemy import Engine

from app.auth import service as auth
from app.db import Database, make_engine
from app.migrate import upgrade
from app.models import Cell, Fixture, MeasurementSession, Rod
from app.robots import service as robots
from app.robots.schemas import ParameterVersionCreate, RobotCreate
from app.sessions import service as sessions
from app.sessions.schemas import SessionUpload
from app.viewer import data, draw
from multical.identify import calibrate
from multical.simulate.session import PAPER_FIXTURE_W_MM, simulate_session


@dataclass(frozen=True)
class Plant:
    engine: Engine
    bare_robot_id: int  # in a cell with no fixture, no session, no version
    calibrated_robot_id: int  # a fixture, a calibration session, an active version
    calibration_session_id: int
    check_session_ids: list[int]


def _session_doc(seed: int, per_position: int) -> dict[str, object]:
    session, _ = simulate_session(per_position=per_position, seed=seed)
    return session.to_dict()


@pytest.fixture(scope="module")
def plant(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Plant]:
    url = f"sqlite:///{tmp_path_factory.mktemp('scene') / 'multical.sqlite3'}"
    upgrade(url)
    engine = make_engine(url, pool_size=2)
    with Database(engine).session(write=True) as db:
        admin = auth.create_user(db, "ada", "password-ada-admin", "admin", None)
        bare = Cell(name="cell-bare")
        cal = Cell(name="cell-cal")
        db.add_all([bare, cal])
        db.flush()
        bare_robot = robots.create_robot(db, RobotCreate(cell_id=bare.id, name="tx90-bare"))
        robot = robots.create_robot(db, RobotCreate(cell_id=cal.id, name="tx90-cal"))
        db.add(Rod(cell_id=cal.id, name="rod", l1_mm=125.0, l2_mm=500.0, gamma_deg=90.0))
        db.add(
            Fixture(
                cell_id=cal.id, name="plate", home_position=1,
                positions_mm=np.asarray(PAPER_FIXTURE_W_MM).tolist(),
            )
        )  # fmt: skip
        db.flush()
        doc = _session_doc(seed=3, per_position=6)
        ms = sessions.upload(db, SessionUpload(cell_id=cal.id, session=doc), admin)
        result = calibrate(doc).to_dict()
        version = robots.create_parameter_version(
            db, robot, ParameterVersionCreate(result=result, session_id=ms.id), admin.id
        )
        version.status = "active"  # arranged: the approval gate is not under test here
        checks = []
        base = dt.datetime(2026, 3, 2, 22, 30, tzinfo=dt.UTC)
        for k, hours in enumerate((0.0, 1.0, 3.0, 26.0)):  # two UTC days
            ck = sessions.upload(
                db,
                SessionUpload(cell_id=cal.id, kind="check", session=_session_doc(10 + k, 1)),
                admin,
            )
            ck.created_at = base + dt.timedelta(hours=hours)
            checks.append(ck.id)
        cal_ms = db.get(MeasurementSession, ms.id)
        assert cal_ms is not None
        cal_ms.created_at = base - dt.timedelta(days=1)
        db.commit()
        ids = (bare_robot.id, robot.id, ms.id)
    yield Plant(engine, ids[0], ids[1], ids[2], checks)
    engine.dispose()


@pytest.fixture(scope="module")
def server() -> Iterator[viser.ViserServer]:
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def _load(plant: Plant, robot_id: int, session_id: int | None) -> data.SceneData:
    with Database(plant.engine).session(write=False) as db:
        return data.load(db, robot_id, session_id)


def _drawn(server: viser.ViserServer, scene: data.SceneData) -> dict[str, dict[str, object]]:
    server.scene.reset()
    reg = draw.Registry()
    draw.fixture(server.scene, reg, scene)
    draw.robot(server.scene, reg, scene, 0)
    draw.clouds(server.scene, reg, scene)
    draw.error_map(server.scene, reg, scene, 100.0)
    return reg.nodes


def test_a_cell_without_a_fixture_draws_none(plant: Plant, server: viser.ViserServer) -> None:
    scene = _load(plant, plant.bare_robot_id, None)
    assert scene.fixture_W_mm.shape == (0, 3)
    nodes = _drawn(server, scene)
    assert not [name for name in nodes if name.startswith("/fixture")], sorted(nodes)
    assert "/robot/ball" in nodes  # the robot is still drawn
    assert nodes["/errors/points"]["points"] == 0
    # a cell with one draws its plate, five positions and the device
    fixtured = _drawn(server, _load(plant, plant.calibrated_robot_id, None))
    assert {"/fixture/plate", "/fixture/device", "/fixture/position_5"} <= set(fixtured)
