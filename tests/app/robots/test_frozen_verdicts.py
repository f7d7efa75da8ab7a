"""A verdict is a recorded fact (app/robots/gate.py), on both databases: the validation
records it with the levels and numbers it was judged on; a level changed afterwards changes
no verdict (the API, the job page and the gate read the record) and approving under changed
levels needs a new validation; an admin's override of a failure stays visible with it; a
job approved after a failure shows that it failed; rows stored before verdicts were keep
what they had (migration 0008).

The levels are changed in the database here (what the admin's PATCH writes, tested with its
audit in test_plant_policy.py): what is tested is what a change does to a verdict.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, text
from sqlalchemy.orm import Session

from app.errors import ProblemError
from app.migrate import downgrade, upgrade
from app.models import AuditEntry, ParameterVersion, Robot, User
from app.robots import gate
from tests.support import verdicts
from tests.support.api import assert_problem
from tests.support.databases import BACKENDS
from tests.support.migrations import migrated_cell
from tests.support.world import World

RAISED_WARNING_MM, RAISED_ALARM_MM = 2.0, 2.5  # above the 1.5 mm the failing device is off


@pytest.fixture(scope="module")
def example() -> verdicts.Example:
    return verdicts.load_example()


def _set_levels(db: Session, robot_id: int, warning_mm: float, alarm_mm: float) -> None:
    robot = db.get_one(Robot, robot_id)
    robot.warning_level_mm, robot.alarm_level_mm = warning_mm, alarm_mm
    db.commit()


def _page(client: TestClient, who: str, path: str) -> str:
    client.cookies.clear()
    r = client.post("/api/v1/auth/login", json={"username": who, "password": "password-" + who})
    assert r.status_code == 200, r.text
    page = client.get(path)
    assert page.status_code == 200, page.text
    return page.text


def test_a_level_change_after_validation_changes_no_verdict_and_needs_a_new_validation(
    client: TestClient, world: World, db: Session, example: verdicts.Example
) -> None:
    recal = verdicts.at_validation(db, client, world, example, verdicts.OFF_MM)
    url = f"/api/v1/recalibrations/{recal.id}"
    viewer = world.auth("viewer")
    before = client.get(url, headers=viewer).json()
    assert before["verdict"]["outcome"] == "FAILED" and before["verdict"]["recorded"] is True
    assert before["verdict"]["warning_mm"] == 0.3 and before["levels_changed"] is None

    # the failing line is raised above the error: the verdict stays as it was judged
    _set_levels(db, recal.robot_id, RAISED_WARNING_MM, RAISED_ALARM_MM)
    after = client.get(url, headers=viewer).json()
    assert after["verdict"] == before["verdict"]
    assert "0.300 mm" in after["levels_changed"] and "2.000 mm" in after["levels_changed"]
    assert "validate again" in after["next_action"]
    version_url = f"/api/v1/parameter-versions/{recal.candidate_version_id}"
    assert client.get(f"{version_url}/verdict", headers=viewer).json() == before["verdict"]
    # nobody approves it now, not even an admin's override: it needs a new validation
    refused = assert_problem(client.post(f"{url}/approve", headers=world.auth("operator")), 409)
    assert "levels changed" in refused["detail"] and f"{recal.id}/revalidate" in refused["detail"]
    body = {"override": True, "reason": "the line is 2 mm now, the candidate is fine"}
    assert_problem(client.post(f"{url}/approve", json=body, headers=world.auth("admin")), 409)
    assert_problem(client.post(f"{version_url}/activate", headers=world.auth("admin")), 409)
    html = _page(client, "operator", f"/jobs/{recal.id}")
    assert 'id="verdict-result">FAILED<' in html and "0.300 mm" in html
    assert 'id="levels-changed"' in html and "Validate again" in html
    assert "Approve and activate" not in html

    # a new validation is judged against the levels now; the first verdict stays recorded
    r = client.post(f"{url}/revalidate", headers=world.auth("operator"))
    assert r.status_code == 200, r.text
    assert r.json()["state"] == "validating" and r.json()["verdict"] is None
    assert [v["outcome"] for v in r.json()["verdicts"]] == ["FAILED"]
    db.refresh(recal)
    verdicts.validate(db, client, world, example, recal, verdicts.OFF_MM)
    again = client.get(url, headers=viewer).json()
    assert again["verdict"]["outcome"] == "PASSED" and again["levels_changed"] is None
    assert again["verdict"]["warning_mm"] == RAISED_WARNING_MM
    assert [(v["outcome"], v["warning_mm"]) for v in again["verdicts"]] == [
        ("FAILED", 0.3),
        ("PASSED", RAISED_WARNING_MM),
    ]
    assert again["ever_failed"] is True
    r = client.post(f"{url}/approve", headers=world.auth("operator"))
    assert r.status_code == 200 and r.json()["state"] == "active", r.text
    # the approved job shows that it failed once, with the level it failed at
    html = _page(client, "viewer", f"/jobs/{recal.id}")
    assert 'id="verdict-result">PASSED<' in html and 'id="ever-failed"' in html
    assert "FAILED a validation" in html and "against warning 0.300 mm" in html
    (entry,) = db.scalars(select(AuditEntry).where(AuditEntry.action == "recalibration.revalidate"))
    assert entry.details["warning_mm"] == RAISED_WARNING_MM


def test_an_override_of_a_failed_verdict_stays_visible_after_the_levels_change(
    client: TestClient, world: World, db: Session, example: verdicts.Example
) -> None:
    recal = verdicts.at_validation(db, client, world, example, verdicts.OFF_MM)
    url = f"/api/v1/recalibrations/{recal.id}"
    reason = "the customer accepts 1.5 mm until the Monday service"
    r = client.post(
        f"{url}/approve", json={"override": True, "reason": reason}, headers=world.auth("admin")
    )
    assert r.status_code == 200, r.text
    _set_levels(db, recal.robot_id, RAISED_WARNING_MM, RAISED_ALARM_MM)
    shown = client.get(url, headers=world.auth("viewer")).json()
    v = shown["verdict"]
    assert (v["outcome"], v["warning_mm"], v["overridden_by"]) == ("FAILED", 0.3, "admin")
    assert v["override_reason"] == reason and v["overridden_at"] is not None
    assert "FAILED" in v["summary"] and "overridden by admin at" in v["summary"]
    html = _page(client, "viewer", f"/jobs/{recal.id}")
    assert 'id="verdict-result">FAILED<' in html and "PASSED" not in html
    assert 'id="verdict-override"' in html and reason in html
    assert "overridden by <strong>admin</strong>" in html


def test_the_gate_reads_the_recorded_verdict_not_todays_levels(
    client: TestClient, world: World, db: Session, example: verdicts.Example
) -> None:
    """A candidate that passed at 0.3 mm is not approved once the line is tightened below
    its error (nor re-judged into a failure): it needs a new validation, on every route."""
    recal = verdicts.at_validation(db, client, world, example, 0.0)
    passed = client.get(f"/api/v1/recalibrations/{recal.id}", headers=world.auth("viewer"))
    assert passed.json()["verdict"]["outcome"] == "PASSED"
    _set_levels(db, recal.robot_id, 0.001, 0.002)
    for path in (
        f"/api/v1/recalibrations/{recal.id}/approve",
        f"/api/v1/parameter-versions/{recal.candidate_version_id}/activate",
    ):
        refused = assert_problem(client.post(path, headers=world.auth("operator")), 409)
        assert "levels changed" in refused["detail"], refused
    version = db.get_one(ParameterVersion, recal.candidate_version_id)
    verdict = gate.verdict(db, version)
    assert verdict.passed and verdict.recorded and verdict.warning_mm == 0.3


@pytest.mark.parametrize("backend", BACKENDS)
def test_migration_0008_records_the_verdicts_stored_before(backend: str, tmp_path: Path) -> None:
    """Rows validated before 0008: a validation that wrote its levels keeps them (and its
    admin's override); one without levels reads "levels not recorded" and is approved only
    after a new validation."""
    with migrated_cell(backend, tmp_path) as at:
        url, engine, robot_id, cell_id = at.url, at.engine, at.robot_id, at.cell_id
        with Session(engine) as db:
            admin = User(username="boss", password_hash="x", role="admin")
            db.add(admin)
            db.commit()
            admin_id = admin.id
        downgrade(url, "0006")
        numbers: dict[str, Any] = {"after_max_mm": 0.42, "after_rms_mm": 0.3, "job_id": 7}
        with engine.begin() as conn:
            for n in (1, 2):
                conn.execute(
                    text(
                        "INSERT INTO parameter_versions (id, robot_id, version, status, mdh, "
                        "result, solver_options, note, created_at) VALUES (:id, :r, :id, "
                        "'candidate', '[]', '{}', '{}', '', CURRENT_TIMESTAMP)"
                    ),
                    {"id": n, "r": robot_id},
                )
            recorded = {**numbers, "warning_mm": 0.3, "alarm_mm": 0.5, "passed": False}
            for rid, validation, override in ((1, recorded, "a reason"), (2, numbers, None)):
                conn.execute(
                    text(
                        "INSERT INTO recalibrations (id, cell_id, robot_id, state, "
                        "n_configurations, position_order, step, candidate_version_id, "
                        "validation, attempt, created_at, updated_at, decided_by_id, "
                        "override_reason, finished_at) VALUES (:id, :c, :r, :state, 20, "
                        "'[]', 5, :id, :v, 0, CURRENT_TIMESTAMP, CURRENT_TIMESTAMP, :d, :o, "
                        "CURRENT_TIMESTAMP)"
                    ),
                    {
                        "id": rid,
                        "c": cell_id,
                        "r": robot_id,
                        "state": "active" if override else "awaiting_approval",
                        "v": json.dumps(validation),
                        "d": admin_id if override else None,
                        "o": override,
                    },
                )
        upgrade(url)
        with Session(engine) as db:
            robot = db.get_one(Robot, robot_id)
            kept = gate.verdict(db, db.get_one(ParameterVersion, 1))
            assert (kept.outcome, kept.warning_mm, kept.alarm_mm) == ("FAILED", 0.3, 0.5)
            assert kept.overridden_by == "boss" and kept.override_reason == "a reason"
            assert kept.judged_at is None and kept.after_max_mm == 0.42
            legacy = gate.verdict(db, db.get_one(ParameterVersion, 2))
            assert legacy.outcome == "LEVELS NOT RECORDED" and not legacy.passed
            assert legacy.warning_mm is None and "levels not recorded" in legacy.summary
            with pytest.raises(ProblemError) as refused:
                gate.require(legacy, robot, db.get_one(User, admin_id), None, "body")
            assert refused.value.status == 409 and "not recorded" in refused.value.detail
            kinds = set(db.scalars(text("SELECT kind FROM recalibrations")))
            assert kinds == {"recalibration"}
