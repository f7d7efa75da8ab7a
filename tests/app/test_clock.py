"""One clock (app.clock): simulated and shared clocks, and the service on the clock its factory
was given: schedules fall due on it, readings are checked against it, and a check's time is
when the cell measured it."""

from __future__ import annotations

import datetime as dt
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Connection, Engine, select
from sqlalchemy.orm import Session, sessionmaker

from app import clock
from app.db import Database
from app.main import create_app
from app.models import CheckResult, CheckSet, Job, ParameterVersion, Schedule
from app.monitoring.service import evaluate_job
from tests.support.api import assert_problem
from tests.support.world import World, test_settings

START = dt.datetime(2030, 1, 1, 6, 0, tzinfo=dt.UTC)


def test_a_simulated_clock_moves_only_as_told() -> None:
    wall = [100.0]
    c = clock.SimulatedClock(START, scale=0.0, wall=lambda: wall[0])
    wall[0] += 50.0
    assert c.now() == START  # scale 0 stands still
    assert c.advance(86400.0) == START + dt.timedelta(days=1)
    c.set_scale(1200.0)
    wall[0] += 3.0
    assert c.now() == START + dt.timedelta(days=1, seconds=3600)
    c.set_scale(1.0)  # a person's pace: the time so far is kept
    wall[0] += 60.0
    assert c.now() == START + dt.timedelta(days=1, seconds=3660)
    with pytest.raises(ValueError, match="seconds is -1"):
        c.advance(-1)
    with pytest.raises(ValueError, match="scale is -2"):
        c.set_scale(-2)
    with pytest.raises(ValueError, match="start: give a timezone-aware"):
        clock.SimulatedClock(dt.datetime(2030, 1, 1))


def _read_in_another_process(path: Path) -> dt.datetime:
    code = (
        "import sys; from app import clock; print(clock.from_file(sys.argv[1]).now().isoformat())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True
    )
    return dt.datetime.fromisoformat(out.stdout.strip())


def test_a_shared_clock_is_one_time_for_several_processes(tmp_path: Path) -> None:
    path = tmp_path / "clock.json"
    writer = clock.SharedClock.create(path, START, scale=0.0)
    assert _read_in_another_process(path) == START
    writer.advance(2 * 86400.0)
    reader = clock.SharedClock(path)
    assert reader.now() == START + dt.timedelta(days=2)
    assert _read_in_another_process(path) == START + dt.timedelta(days=2)
    writer.set_scale(1200.0)
    assert reader.scale == 1200.0  # a reader sees the writer's change
    assert reader.now() >= START + dt.timedelta(days=2)
    (tmp_path / "other.json").write_text('{"format": "something/1"}')
    with pytest.raises(ValueError, match=r"not a multical\.clock/1 clock file"):
        clock.SharedClock(tmp_path / "other.json")


@pytest.fixture
def sim() -> Iterator[clock.SimulatedClock]:
    c = clock.SimulatedClock(START, scale=0.0)
    yield c
    clock.install(clock.SystemClock())  # the next test's process clock


@pytest.fixture
def sim_client(
    database_url: str, connection: Connection, engine: Engine, sim: clock.SimulatedClock
) -> Iterator[TestClient]:
    database = Database(engine)
    bound = sessionmaker(
        bind=connection, join_transaction_mode="create_savepoint", expire_on_commit=False
    )
    database.read_sessions = database.write_sessions = bound
    app = create_app(test_settings(database_url), database, clock=sim)
    assert app.state.clock is sim
    with TestClient(app) as c:
        yield c


def _checkable(db: Session, world: World) -> CheckSet:
    """Robot A with an active version, a current check set of 3 targets and a 1 h schedule."""
    robot = world.robots["A"]
    version = ParameterVersion(
        robot_id=robot.id, version=1, status="active", mdh=robot.nominal_mdh, result={},
        activated_at=START,
    )  # fmt: skip
    db.add(version)
    db.flush()
    targets = [[float(i), 10.0, 80.0, 0.0, 30.0, 0.0] for i in range(3)]
    cs = CheckSet(robot_id=robot.id, parameter_version_id=version.id, position=1,
                  targets_deg=targets, is_current=True)  # fmt: skip
    db.add(cs)
    db.add(Schedule(robot_id=robot.id, kind="check", interval_s=3600, next_due_at=START))
    db.commit()
    return cs


def _readings(offer: dict[str, Any], at: dt.datetime) -> list[dict[str, Any]]:
    return [
        {"target_id": t["target_id"], "joints_deg": t["joints_deg"],
         "displacement_mm": [0.01, -0.02, 0.0], "measured_at": at.isoformat()}
        for t in offer["targets"]
    ]  # fmt: skip


def test_the_wall_clock_is_the_systems_unless_the_settings_name_a_file(tmp_path: Path) -> None:
    """Liveness (sessions, tokens, heartbeats) is on the wall clock; a test's
    MULTICAL_WALL_CLOCK_FILE is moved past a timeout instead of waited out."""
    url = f"sqlite:///{tmp_path / 'multical.sqlite3'}"
    wall = clock.SharedClock.create(tmp_path / "wall.json", scale=1.0)
    try:
        create_app(test_settings(url, wall_clock_file=str(wall.path)))
        wall.advance(3600)
        assert clock.wall_now() - dt.datetime.now(dt.UTC) > dt.timedelta(minutes=59)
        create_app(test_settings(url))
        assert clock.wall_now() - dt.datetime.now(dt.UTC) < dt.timedelta(minutes=59)
    finally:
        clock.install_wall(None)


def test_the_service_runs_schedules_and_checks_on_its_clock(
    sim_client: TestClient, sim: clock.SimulatedClock, db: Session, world: World
) -> None:
    _checkable(db, world)
    gw = world.auth("A")
    offer = sim_client.get("/api/v1/gateway/next-job", headers=gw).json()  # due at START
    readings_url = f"/api/v1/gateway/jobs/{offer['job_id']}/readings"
    # a cell whose clock runs 10 min ahead of the server's is told so, by field
    ahead = _readings(offer, START + dt.timedelta(minutes=10))
    r = sim_client.post(readings_url, json=ahead, headers=gw | {"Idempotency-Key": "a"})
    detail = assert_problem(r, 422, "body[0].measured_at")["detail"]
    assert "600 s after the server's time 2030-01-01T06:00:00+00:00" in detail
    measured = START + dt.timedelta(minutes=4)  # within the 300 s tolerance
    r = sim_client.post(
        readings_url, json=_readings(offer, measured), headers=gw | {"Idempotency-Key": "b"}
    )
    assert r.status_code == 201, r.text
    sim.advance(3 * 60.0)
    assert sim_client.post(
        f"/api/v1/gateway/jobs/{offer['job_id']}/complete", headers=gw
    ).is_success
    job = db.get(Job, offer["job_id"])
    assert job is not None and job.finished_at == START + dt.timedelta(minutes=3)
    result = evaluate_job(db, job, test_settings(""))
    assert result is not None and result.measured_at == measured  # the cell's time
    db.commit()
    # the next check falls due on the service's clock: not before an hour has passed on it
    assert sim_client.get("/api/v1/gateway/next-job", headers=gw).status_code == 204
    sim.advance(3600.0)
    assert sim_client.get("/api/v1/gateway/next-job", headers=gw).json()["kind"] == "check"
    schedule = db.scalar(select(Schedule).where(Schedule.robot_id == world.robots["A"].id))
    assert schedule is not None
    db.refresh(schedule)
    assert schedule.next_due_at == START + dt.timedelta(seconds=3 * 60 + 3600 + 3600)
    rows = db.scalars(select(CheckResult).where(CheckResult.robot_id == world.robots["A"].id))
    assert [c.measured_at for c in rows] == [measured]
