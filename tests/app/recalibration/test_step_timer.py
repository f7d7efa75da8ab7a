"""The job page's step timer counts from the time the recalibration entered its state
(``recalibrations.state_since``, migration 0010), on the service's clock: a write of the row
that is not a state change (``updated_at`` moves with any) does not restart it. On both
databases, with the app's plant clock a simulation the test advances."""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text
from sqlalchemy.orm import Session

from app import clock
from app.migrate import downgrade, upgrade
from app.models import Recalibration
from app.models.jobs import RecalibrationState as S
from app.recalibration import repository
from tests.support.databases import BACKENDS
from tests.support.migrations import migrated_cell
from tests.support.world import World

START = dt.datetime(2026, 12, 24, 8, 0, tzinfo=dt.UTC)


@pytest.fixture
def sim() -> Iterator[clock.SimulatedClock]:
    """The plant clock, standing still until the test advances it."""
    before = clock.current()
    sim = clock.SimulatedClock(START)
    clock.install(sim)
    yield sim
    clock.install(before)


def _validating(db: Session, world: World) -> Recalibration:
    """A recalibration of robot A moved from solving to validating (the solve's own move)."""
    robot = world.robots["A"]
    recal = Recalibration(cell_id=robot.cell_id, robot_id=robot.id, state=S.SOLVING,
                          n_configurations=10, position_order=[2, 1], step=2)  # fmt: skip
    db.add(recal)
    db.flush()
    assert repository.compare_and_set(db, recal, S.SOLVING, state=S.VALIDATING)
    db.commit()
    return recal


def _page(client: TestClient, path: str) -> str:
    client.cookies.clear()
    r = client.post(
        "/api/v1/auth/login", json={"username": "viewer", "password": "password-viewer"}
    )
    assert r.status_code == 200, r.text
    page = client.get(path)
    assert page.status_code == 200, page.text
    return page.text


def test_a_write_during_validation_does_not_restart_the_step_timer(
    client: TestClient, world: World, db: Session, sim: clock.SimulatedClock
) -> None:
    recal = _validating(db, world)
    began = sim.now()
    sim.advance(150)
    # a write of the row that is no state change: its updated_at moves (onupdate)
    recal.validation = {"note": "the validation check is under way"}
    db.commit()
    db.refresh(recal)
    assert recal.state == S.VALIDATING and recal.updated_at == began + dt.timedelta(seconds=150)
    sim.advance(15)
    out = client.get(f"/api/v1/recalibrations/{recal.id}", headers=world.auth("viewer")).json()
    assert out["state"] == "validating" and out["busy"] is True
    assert dt.datetime.fromisoformat(out["busy_since"]) == began
    assert dt.datetime.fromisoformat(out["state_since"]) == began
    assert out["busy_for_s"] == 165.0  # the service's clock: 150 s + 15 s since it began
    html = _page(client, f"/jobs/{recal.id}")
    assert 'data-elapsed-s="165"' in html
    assert "working for 2 min 45 s" in html


def test_every_state_change_stamps_state_since(
    client: TestClient, world: World, db: Session, sim: clock.SimulatedClock
) -> None:
    recal = _validating(db, world)
    assert recal.state_since == START
    sim.advance(60)
    assert repository.compare_and_set(db, recal, S.VALIDATING, state=S.AWAITING_APPROVAL)
    db.commit()
    db.refresh(recal)
    assert recal.state_since == START + dt.timedelta(seconds=60)
    out = client.get(f"/api/v1/recalibrations/{recal.id}", headers=world.auth("viewer")).json()
    assert out["busy"] is False and out["busy_since"] is None and out["busy_for_s"] is None
    sim.advance(60)  # a write without a state: the state's time stays
    assert repository.compare_and_set(db, recal, S.AWAITING_APPROVAL, reason="a note")
    db.commit()
    db.refresh(recal)
    assert recal.state_since == START + dt.timedelta(seconds=60)
    assert recal.updated_at == START + dt.timedelta(seconds=120)
    sim.advance(60)  # active, then superseded by a later version's activation
    assert repository.compare_and_set(db, recal, S.AWAITING_APPROVAL, state=S.ACTIVE)
    db.commit()
    assert repository.supersede_active(db, recal.robot_id, keep_version_id=-1) == [recal.id]
    db.commit()
    db.refresh(recal)
    assert recal.state == S.SUPERSEDED
    assert recal.state_since == START + dt.timedelta(seconds=180)


@pytest.mark.parametrize("backend", BACKENDS)
def test_migration_0010_takes_state_since_from_updated_at(backend: str, tmp_path: Path) -> None:
    """Rows stored before 0010 take their updated_at as the time of their state; down and up
    again keeps the rows."""
    with migrated_cell(backend, tmp_path) as at:
        url, engine, robot_id, cell_id = at.url, at.engine, at.robot_id, at.cell_id
        downgrade(url, "0009")

        def stored(t: dt.datetime) -> dt.datetime:  # as the app stores it (app.models.base)
            return t.replace(tzinfo=None) if backend == "sqlite" else t

        with engine.begin() as conn:
            conn.execute(
                text(
                    "INSERT INTO recalibrations (id, kind, cell_id, robot_id, state, "
                    "n_configurations, position_order, step, attempt, created_at, updated_at) "
                    "VALUES (1, 'recalibration', :c, :r, 'validating', 10, :order, 2, 3, :t0, :t1)"
                ),
                {
                    "c": cell_id,
                    "r": robot_id,
                    "order": json.dumps([2, 1]),
                    "t0": stored(START),
                    "t1": stored(START + dt.timedelta(minutes=7)),
                },
            )
        upgrade(url)
        with Session(engine) as db:
            recal = db.get_one(Recalibration, 1)
            assert recal.state_since == START + dt.timedelta(minutes=7)
        downgrade(url, "0009")
        upgrade(url)
        with Session(engine) as db:
            assert db.get_one(Recalibration, 1).state_since == START + dt.timedelta(minutes=7)
