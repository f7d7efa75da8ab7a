"""The approval gate (app/robots/gate.py), in process, on both databases: a candidate whose
validation fails cannot be approved or activated by any route without an admin's override
with a written reason, which lands in the audit log; approving supersedes the recalibration
that was active before.

A recalibration is arranged at its validation: the candidate is the example TX90 session
calibrated by the library; the validation check's targets are that session's position-1
configurations, run through the real gateway routes; its readings are the session's own
(the candidate fits them: it passes) or the same with the device 1.5 mm off (it fails, by
what the validation computes, not by a number written here).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, text
from sqlalchemy.orm import Session

from app.migrate import downgrade, upgrade
from app.models import Alarm, AuditEntry, MonitorState, ParameterVersion, Recalibration
from app.models.jobs import RecalibrationState
from app.models.monitoring import AlarmKind, AlarmLevel, Level
from app.monitoring import service as monitoring
from app.recalibration import service as recalibration
from app.robots import service as robots
from tests.support import verdicts
from tests.support.api import assert_problem
from tests.support.databases import BACKENDS
from tests.support.migrations import migrated_cell
from tests.support.world import World

OFF_MM = verdicts.OFF_MM


@pytest.fixture(scope="module")
def example() -> verdicts.Example:
    return verdicts.load_example()


def _at_validation(
    db: Session, client: TestClient, world: World, example: Any, off_mm: float
) -> Recalibration:
    return verdicts.at_validation(db, client, world, example, off_mm)


def _audit(db: Session, action: str) -> list[AuditEntry]:
    return list(db.scalars(select(AuditEntry).where(AuditEntry.action == action)))


def test_a_failed_candidate_is_refused_unless_an_admin_overrides_with_a_reason(
    client: TestClient, world: World, db: Session, example: Any
) -> None:
    recal = _at_validation(db, client, world, example, OFF_MM)
    url = f"/api/v1/recalibrations/{recal.id}"
    shown = client.get(url, headers=world.auth("viewer")).json()
    verdict = shown["verdict"]
    assert verdict["passed"] is False and verdict["basis"] == "validation"
    assert verdict["after_max_mm"] >= verdict["warning_mm"] == world.robots["A"].warning_level_mm
    assert recal.validation is not None
    assert len(verdict["errors_after_mm"]) == len(recal.validation["targets_deg"])
    # the normal approval, by an operator or an admin without the override: 409 with numbers
    for who in ("operator", "admin"):
        refused = assert_problem(client.post(f"{url}/approve", headers=world.auth(who)), 409)
        assert f"{verdict['after_max_mm']:.3f} mm" in refused["detail"]
        assert "warning" in refused["detail"] and "Measure again" in refused["detail"]
    # the version's own route holds the same gate
    version_url = f"/api/v1/parameter-versions/{recal.candidate_version_id}"
    assert_problem(client.post(f"{version_url}/activate", headers=world.auth("admin")), 409)
    # an operator cannot override; an admin must write a reason
    body = {"override": True, "reason": "the customer accepts 1.5 mm until Monday's service"}
    assert_problem(
        client.post(f"{url}/approve", json=body, headers=world.auth("operator")),
        403,
        "body.override",
    )
    assert_problem(
        client.post(f"{url}/approve", json={"override": True}, headers=world.auth("admin")),
        422,
        "body.reason",
    )
    db.expire_all()
    assert db.get_one(ParameterVersion, recal.candidate_version_id).status == "candidate"
    assert db.get_one(Recalibration, recal.id).state == RecalibrationState.AWAITING_APPROVAL
    assert not _audit(db, "parameter_version.override")
    # the admin's override lands, with the reason and the numbers in the audit log
    r = client.post(f"{url}/approve", json=body, headers=world.auth("admin"))
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["state"] == "active" and out["decided_by"] == "admin"
    assert out["override_reason"] == body["reason"]
    db.expire_all()
    assert db.get_one(ParameterVersion, recal.candidate_version_id).status == "active"
    (entry,) = _audit(db, "parameter_version.override")
    assert entry.actor_user_id == world.users["admin"].id
    assert entry.entity_id == recal.candidate_version_id
    assert entry.details["reason"] == body["reason"]
    assert "FAILED" in entry.details["verdict"]
    assert entry.details["after_max_mm"] == pytest.approx(verdict["after_max_mm"])


def test_a_passing_candidate_is_approved_and_supersedes_the_active_recalibration(
    client: TestClient, world: World, db: Session, example: Any
) -> None:
    first = _at_validation(db, client, world, example, 0.0)
    assert client.get(f"/api/v1/recalibrations/{first.id}").status_code == 401
    verdict = client.get(f"/api/v1/recalibrations/{first.id}", headers=world.auth("viewer")).json()[
        "verdict"
    ]
    assert verdict["passed"] is True, verdict
    r = client.post(f"/api/v1/recalibrations/{first.id}/approve", headers=world.auth("operator"))
    assert r.status_code == 200 and r.json()["state"] == "active", r.text
    assert r.json()["decided_by"] == "operator" and r.json()["override_reason"] is None
    cs = monitoring.current_check_set(db, world.robots["A"].id)
    assert first.validation is not None
    assert cs is not None and cs.id == first.validation["check_set_id"] and cs.baseline
    second = _at_validation(db, client, world, example, 0.0)
    r = client.post(f"/api/v1/recalibrations/{second.id}/approve", headers=world.auth("operator"))
    assert r.status_code == 200, r.text
    states = {
        r["id"]: r["state"]
        for r in client.get(
            "/api/v1/recalibrations",
            params={"robot_id": world.robots["A"].id},
            headers=world.auth("viewer"),
        ).json()["items"]
    }
    assert states == {first.id: "superseded", second.id: "active"}


def test_the_activate_route_judges_an_uploaded_version_by_its_residuals(
    client: TestClient, world: World, db: Session, example: Any
) -> None:
    """A version no recalibration validated carries its identification residuals; a poor
    one (residuals past the warning level) needs the override on the activate route too."""
    _, result = example
    robot = world.robots["A"]
    poor = json.loads(json.dumps(result))
    poor["residuals"]["max_mm"] = robot.warning_level_mm + 0.7  # an upload that fits badly
    versions = f"/api/v1/robots/{robot.id}/parameter-versions"
    good_v = client.post(versions, json={"result": result}, headers=world.auth("operator")).json()
    poor_v = client.post(versions, json={"result": poor}, headers=world.auth("operator")).json()
    v = client.get(
        f"/api/v1/parameter-versions/{poor_v['id']}/verdict", headers=world.auth("viewer")
    ).json()
    assert v["passed"] is False and v["basis"] == "identification residuals"
    activate = f"/api/v1/parameter-versions/{poor_v['id']}/activate"
    refused = assert_problem(client.post(activate, headers=world.auth("admin")), 409, "body")
    assert "not below the warning level" in refused["detail"]
    body = {"override": True, "reason": "restoring the plant's version from the backup"}
    assert_problem(client.post(activate, json=body, headers=world.auth("operator")), 403)
    r = client.post(activate, json=body, headers=world.auth("admin"))
    assert r.status_code == 200 and r.json()["status"] == "active", r.text
    assert [e.details["reason"] for e in _audit(db, "parameter_version.override")] == [
        body["reason"]
    ]
    good = f"/api/v1/parameter-versions/{good_v['id']}/activate"
    r = client.post(good, headers=world.auth("operator"))
    assert r.status_code == 200 and r.json()["status"] == "active", r.text


def _page(client: TestClient, who: str, path: str) -> str:
    client.cookies.clear()
    r = client.post("/api/v1/auth/login", json={"username": who, "password": "password-" + who})
    assert r.status_code == 200, r.text
    page = client.get(path)
    assert page.status_code == 200, page.text
    return page.text


def test_the_job_page_states_the_verdict_and_offers_no_approval_of_a_failure(
    client: TestClient, world: World, db: Session, example: Any
) -> None:
    """The first render (the browser tests in tests/dashboard drive the same page live)."""
    failed = _at_validation(db, client, world, example, OFF_MM)
    after_max = client.get(
        f"/api/v1/recalibrations/{failed.id}", headers=world.auth("viewer")
    ).json()["verdict"]["after_max_mm"]
    html = _page(client, "operator", f"/jobs/{failed.id}")
    assert 'id="verdict-result">FAILED<' in html and f"{after_max:.3f} mm" in html
    assert "Approve and activate" not in html and 'id="override"' not in html
    assert "Reject and measure again" in html and "cannot be approved" in html
    html = _page(client, "admin", f"/jobs/{failed.id}")
    assert 'id="override"' in html and "Approve and activate" not in html
    number = db.get_one(ParameterVersion, failed.candidate_version_id).version
    assert f"FAILED validation and activate candidate v{number} " in html
    r = client.post(
        f"/api/v1/recalibrations/{failed.id}/reject",
        json={"reason": "measuring again"},
        headers=world.auth("operator"),
    )
    assert r.status_code == 200, r.text
    passed = _at_validation(db, client, world, example, 0.0)
    html = _page(client, "operator", f"/jobs/{passed.id}")
    assert 'id="verdict-result">PASSED<' in html and "Approve and activate" in html
    assert "Validation PASSED (after: RMS" in html and "warning 0.300 mm" in html


def test_an_alarm_links_the_recalibration_it_proposed(
    client: TestClient, world: World, db: Session
) -> None:
    robot, cell = world.robots["A"], world.cells["A"]
    fixture = robots.current_fixture(db, cell.id)
    assert fixture is not None
    fixture.base_origin_mm, fixture.base_yaw_deg = [600.0, -100.0, -200.0], 0.0
    alarm = Alarm(cell_id=cell.id, robot_id=robot.id, kind=AlarmKind.ROBOT, level=AlarmLevel.ALARM)
    other = Alarm(
        cell_id=cell.id, robot_id=robot.id, kind=AlarmKind.DEVICE, level=AlarmLevel.WARNING
    )
    db.add_all([alarm, other])
    db.flush()
    recal = recalibration.propose_for_alarm(db, None, robot, alarm.id)
    assert recal is not None and recal.alarm_id == alarm.id
    # a second alarm-level alarm proposes nothing while one is open
    assert recalibration.propose_for_alarm(db, None, robot, other.id) is None
    db.commit()
    viewer = world.auth("viewer")
    assert client.get(f"/api/v1/alarms/{alarm.id}", headers=viewer).json()["recalibration_id"] == (
        recal.id
    )
    listed = {
        a["id"]: a["recalibration_id"]
        for a in client.get("/api/v1/alarms", headers=viewer).json()["items"]
    }
    assert listed == {alarm.id: recal.id, other.id: None}
    shown = client.get(f"/api/v1/recalibrations/{recal.id}", headers=viewer).json()
    assert shown["alarm_id"] == alarm.id and shown["state"] == "planning"
    html = _page(client, "viewer", f"/jobs/{recal.id}")
    assert f'href="/alarms?state=all#alarm-{alarm.id}"' in html


@pytest.mark.parametrize("backend", BACKENDS)
def test_migration_0004_supersedes_active_recalibrations_whose_version_is_not(
    backend: str, tmp_path: Path
) -> None:
    """Before 0004 an approved recalibration stayed ``active`` for good; the upgrade marks
    those whose version is no longer the robot's active one ``superseded`` (a downgrade
    turns them back), and keeps the one whose version is active."""
    with migrated_cell(backend, tmp_path) as at:
        url, engine = at.url, at.engine
        with Session(engine) as db:
            old, new = (
                ParameterVersion(robot_id=at.robot_id, version=n, status=s, mdh=[], result={})
                for n, s in ((1, "superseded"), (2, "active"))
            )
            db.add_all([old, new])
            db.flush()
            recals = [
                Recalibration(
                    cell_id=at.cell_id,
                    robot_id=at.robot_id,
                    state=RecalibrationState.ACTIVE,
                    n_configurations=20,
                    candidate_version_id=v.id,
                )
                for v in (old, new)
            ]
            db.add_all(recals)
            db.commit()
            ids = [r.id for r in recals]
        downgrade(url, "0003")  # the old schema: both say active, as they did
        upgrade(url)
        with engine.connect() as conn:
            rows = conn.execute(text("SELECT id, state FROM recalibrations")).all()
            states: dict[int, str] = {id_: state for id_, state in rows}
        assert states == {ids[0]: "superseded", ids[1]: "active"}


def test_the_monitoring_status_reads_the_conditions_without_writing(
    client: TestClient, world: World, db: Session
) -> None:
    robot = world.robots["A"]
    url = f"/api/v1/robots/{robot.id}/monitoring"
    r = client.get(url, headers=world.auth("viewer"))
    assert r.status_code == 200, r.text
    assert (r.json()["robot_level"], r.json()["device_level"]) == ("ok", "ok")
    assert db.scalar(select(func.count()).select_from(MonitorState)) == 0  # a GET wrote none
    db.add(MonitorState(robot_id=robot.id, kind=AlarmKind.DEVICE, level=Level.WARNING))
    db.commit()
    r = client.get(url, headers=world.auth("viewer"))
    assert (r.json()["robot_level"], r.json()["device_level"]) == ("ok", "warning")
