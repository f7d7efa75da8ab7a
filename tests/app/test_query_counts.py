"""Every list endpoint makes a number of SQL statements that does not grow with its rows.

Statements are counted with a ``before_cursor_execute`` listener on the real engine while
one request runs (after a warm-up request of the same kind, so one-off work such as a token's
first stamp is not counted), on a page of N rows and again on a page of 3N rows; the counts
must be equal. Each arrangement fills every field the list shows (users who acknowledged,
comments, readings), so a per-row query would show.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from conftest import TX90_LIMITS_OK_JOINTS, World
from fastapi.testclient import TestClient
from sqlalchemy import Engine, event
from sqlalchemy.orm import Session

from app.models import (
    Alarm,
    AlarmComment,
    Cell,
    CheckResult,
    CheckSet,
    Job,
    MeasurementSession,
    ParameterVersion,
    Reading,
    Recalibration,
)
from app.robots import service as robots
from app.robots.schemas import RobotCreate

N = 4


class StatementCounter:
    def __init__(self, engine: Engine) -> None:
        self.engine, self.n = engine, 0

    def _count(self, *args: Any) -> None:
        self.n += 1

    def __enter__(self) -> StatementCounter:
        event.listen(self.engine, "before_cursor_execute", self._count)
        return self

    def __exit__(self, *exc: object) -> None:
        event.remove(self.engine, "before_cursor_execute", self._count)


def statements(client: TestClient, engine: Engine, path: str, **params: Any) -> tuple[int, Any]:
    """(statements one GET of ``path`` ran, its JSON or text) after a warm-up GET."""
    headers = params.pop("headers", {})
    client.get(path, params=params, headers=headers)
    with StatementCounter(engine) as counter:
        r = client.get(path, params=params, headers=headers)
    assert r.status_code == 200, (path, r.status_code, r.text[:300])
    body = r.json() if r.headers["content-type"].startswith("application/json") else r.text
    return counter.n, body


def constant(
    client: TestClient,
    engine: Engine,
    db: Session,
    add: Callable[[int], None],
    path: str,
    rows: Callable[[Any], int],
    **params: Any,
) -> None:
    """add(k) adds k rows; the counts at N and 3N rows are equal (and the rows are shown)."""
    add(N)
    db.commit()
    small, body = statements(client, engine, path, **params)
    assert rows(body) == N, body
    add(2 * N)
    db.commit()
    large, body = statements(client, engine, path, **params)
    assert rows(body) == 3 * N, body
    assert large == small, f"{path}: {small} statements for {N} rows, {large} for {3 * N}"


@pytest.fixture
def op(world: World) -> dict[str, str]:
    return world.auth("operator")


def _job(db: Session, world: World, purpose: str = "check", **kw: Any) -> Job:
    cell, robot = world.cells["A"], world.robots["A"]
    job = Job(cell_id=cell.id, robot_id=robot.id, kind="check", purpose=purpose, **kw)
    db.add(job)
    db.flush()
    return job


def items(body: Any) -> int:
    return len(body["items"])


def test_alarms_list(client: TestClient, engine: Engine, db: Session, world: World, op: Any):
    cell, robot = world.cells["A"], world.robots["A"]
    ack, clear = world.users["operator"], world.users["admin"]

    def add(k: int) -> None:
        for _ in range(k):
            alarm = Alarm(cell_id=cell.id, robot_id=robot.id, kind="robot", level="alarm",
                          state="cleared", acknowledged_by_id=ack.id,
                          cleared_by_id=clear.id)  # fmt: skip
            db.add(alarm)
            db.flush()
            for who in (ack, clear):
                db.add(AlarmComment(alarm_id=alarm.id, user_id=who.id, text=f"by {who.username}"))

    constant(client, engine, db, add, "/api/v1/alarms", items, headers=op, limit=100)
    _, body = statements(client, engine, "/api/v1/alarms", headers=op, limit=1)
    shown = body["items"][0]
    assert (shown["acknowledged_by"], shown["cleared_by"]) == ("operator", "admin")
    assert [c["username"] for c in shown["comments"]] == ["operator", "admin"]


def test_sessions_list(client: TestClient, engine: Engine, db: Session, world: World, op: Any):
    cell, robot = world.cells["A"], world.robots["A"]

    def add(k: int) -> None:
        for _ in range(k):
            ms = MeasurementSession(cell_id=cell.id, robot_id=robot.id, kind="check", setup={})
            db.add(ms)
            db.flush()
            for _ in range(2):
                db.add(Reading(session_id=ms.id, position=1, joints_deg=TX90_LIMITS_OK_JOINTS,
                               displacement_mm=[0.0, 0.0, 0.0]))  # fmt: skip

    constant(client, engine, db, add, "/api/v1/sessions", items, headers=op, limit=100)
    _, body = statements(client, engine, "/api/v1/sessions", headers=op, limit=100)
    assert {s["n_readings"] for s in body["items"]} == {2}


def test_jobs_list(client: TestClient, engine: Engine, db: Session, world: World, op: Any):
    def add(k: int) -> None:
        for _ in range(k):
            _job(db, world)

    constant(client, engine, db, add, "/api/v1/jobs", items, headers=op, limit=100)


def test_recalibrations_list(
    client: TestClient, engine: Engine, db: Session, world: World, op: Any
):
    """Each on a robot of its own, decided by one of three users, validated (so its verdict
    reads the robot's lines), with calibration readings counted in its progress."""
    users = list(world.users.values())

    def add(k: int) -> None:
        for _ in range(k):
            cell = Cell(name=f"recal-{db.query(Cell).count()}")
            db.add(cell)
            db.flush()
            robot = robots.create_robot(db, RobotCreate(cell_id=cell.id, name="tx90"))
            recal = Recalibration(cell_id=cell.id, robot_id=robot.id, n_configurations=20,
                                  state="rejected", position_order=[2, 3, 4, 5, 1], step=1,
                                  validation={"after_max_mm": 0.2, "before_max_mm": 0.9},
                                  decided_by_id=users[cell.id % 3].id)  # fmt: skip
            db.add(recal)
            db.flush()
            ms = MeasurementSession(cell_id=cell.id, robot_id=robot.id, kind="calibration",
                                    setup={})  # fmt: skip
            db.add(ms)
            db.flush()
            job = Job(cell_id=cell.id, robot_id=robot.id, kind="calibration", purpose="calibration",
                      recalibration_id=recal.id, session_id=ms.id, state="completed")  # fmt: skip
            db.add(job)
            db.flush()
            q, d = TX90_LIMITS_OK_JOINTS, [0.0, 0.0, 0.0]
            db.add(Reading(session_id=ms.id, job_id=job.id, position=2, joints_deg=q,
                           displacement_mm=d))  # fmt: skip

    path = "/api/v1/recalibrations"
    constant(client, engine, db, add, path, items, headers=op, limit=100)
    _, body = statements(client, engine, path, headers=op, limit=100)
    assert {r["progress"]["readings"] for r in body["items"]} == {1}
    assert {r["decided_by"] for r in body["items"]} == {"viewer", "operator", "admin"}
    assert all(r["verdict"] is not None for r in body["items"])


def test_check_history(client: TestClient, engine: Engine, db: Session, world: World, op: Any):
    robot = world.robots["A"]
    version = ParameterVersion(robot_id=robot.id, version=1, mdh=robot.nominal_mdh, result={})
    db.add(version)
    db.flush()
    cs = CheckSet(robot_id=robot.id, parameter_version_id=version.id, position=1,
                  targets_deg=[TX90_LIMITS_OK_JOINTS])  # fmt: skip
    db.add(cs)
    db.flush()

    def add(k: int) -> None:
        for _ in range(k):
            job = _job(db, world, check_set_id=cs.id, state="completed")
            db.add(CheckResult(robot_id=robot.id, cell_id=robot.cell_id, job_id=job.id,
                               check_set_id=cs.id, robot_drift_mm=0.1))  # fmt: skip

    path = f"/api/v1/robots/{robot.id}/checks"
    constant(client, engine, db, add, path, items, headers=op, limit=100)


def test_fleet_page(client: TestClient, engine: Engine, db: Session, world: World) -> None:
    """The dashboard's fleet: cells, their robots, the last checks and the open alarms."""
    made: list[Cell] = []

    def add(k: int) -> None:
        for _ in range(k):
            cell = Cell(name=f"fleet-{len(made):03d}")
            db.add(cell)
            db.flush()
            robot = robots.create_robot(db, RobotCreate(cell_id=cell.id, name="tx90"))
            db.add(Alarm(cell_id=cell.id, robot_id=robot.id, kind="robot", level="warning"))
            made.append(cell)

    r = client.post(
        "/api/v1/auth/login", json={"username": "viewer", "password": "password-viewer"}
    )
    assert r.status_code == 200

    def shown(html: Any) -> int:
        return sum(f"fleet-{i:03d}" in html for i in range(3 * N))

    constant(client, engine, db, add, "/", shown)


def test_an_alarm_acted_on_answers_who_and_every_comment(
    client: TestClient, db: Session, world: World, op: Any
) -> None:
    """The write routes answer through the same relationships as the list (loaded after the
    change, so the answer holds the new comment and who acted)."""
    cell, robot = world.cells["A"], world.robots["A"]
    alarm = Alarm(cell_id=cell.id, robot_id=robot.id, kind="device", level="warning")
    db.add(alarm)
    db.commit()
    base = f"/api/v1/alarms/{alarm.id}"
    r = client.post(f"{base}/acknowledge", json={"comment": "seen"}, headers=op)
    assert r.status_code == 200, r.text
    assert r.json()["acknowledged_by"] == "operator"
    assert [c["text"] for c in r.json()["comments"]] == ["seen"]
    r = client.post(f"{base}/comments", json={"text": "re-seated"}, headers=op)
    assert r.status_code == 201, r.text
    assert [(c["username"], c["text"]) for c in r.json()["comments"]] == [
        ("operator", "seen"),
        ("operator", "re-seated"),
    ]
    r = client.post(f"{base}/clear", json={"comment": "done"}, headers=world.auth("admin"))
    assert r.status_code == 200, r.text
    assert (r.json()["state"], r.json()["cleared_by"]) == ("cleared", "admin")
    assert [c["text"] for c in r.json()["comments"]][-1] == "done"
