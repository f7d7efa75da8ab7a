"""A controller program with a target near the wrist singularity, through the API on SQLite and
PostgreSQL: its compensation turns axes 4 and 6 by ~16 deg (axis 5 at 0.3 deg), past the 5 deg
default, so the upload is a 422 naming the target and the override, and nothing is stored.
With ``max_joint_change_deg`` (query or JSON body) it is stored with that limit, audited as an
override, listed as one, and a recompensation with another version keeps the limit; a limit
outside (0, 360] is refused naming the field."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import AuditEntry, CompensatedProgram
from tests.app.programs.controllers import activate_version, calibrated, program, upload_text
from tests.compensation import programs_support as ps
from tests.support.api import assert_problem, ok
from tests.support.world import World

NEAR_SINGULAR = ([20, -80, 100, 30, 0.3, 50], 1, 3, "int")  # XP1, axis 5 at 0.3 deg


@pytest.fixture(scope="module")
def results() -> list[dict[str, Any]]:
    return [calibrated("kuka_kr16", seed) for seed in (3, 5)]


@pytest.fixture
def near_singular(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(ps.KRL_POINTS, "XP1", NEAR_SINGULAR)


def _audit(db: Session) -> list[AuditEntry]:
    rows = db.scalars(
        select(AuditEntry).where(AuditEntry.entity_type == "compensated_program")
        .order_by(AuditEntry.id)
    ).all()  # fmt: skip
    return list(rows)


@pytest.mark.usefixtures("near_singular")
def test_a_near_singular_target_is_refused_unless_an_audited_override_allows_it(
    client: TestClient, world: World, db: Session, results: list[dict[str, Any]]
) -> None:
    activate_version(client, world, results[0])
    text, _ = program("krl", results[0])
    r = upload_text(client, world, text, "name=SEAM.dat")
    problem = assert_problem(r, 422, "body")
    assert problem["detail"].startswith(
        "krl program: line 11, column 12: target XP1: compensated, joint 4 turns 15."
    ), problem["detail"]
    assert "the limit is 5 deg" in problem["detail"]
    assert "allow 16 deg with max_joint_change_deg" in problem["detail"]
    assert db.scalar(select(CompensatedProgram.id)) is None and _audit(db) == []

    made = upload_text(client, world, text, "name=SEAM.dat&max_joint_change_deg=16")
    assert made.status_code == 201, made.text
    out = made.json()
    assert out["max_joint_change_deg"] == 16 and out["joint_change_override"] is True
    xp1 = next(t for t in out["targets"] if t["name"] == "XP1")
    assert 15 < xp1["joint_change_deg"] < 16
    create, override = _audit(db)
    assert (create.action, override.action) == (
        "compensated_program.create",
        "compensated_program.joint_change_override",
    )
    assert create.details["max_joint_change_deg"] == 16
    assert override.details["targets_past_default"] == ["XP1"]
    assert override.details["default_deg"] == 5
    assert abs(override.details["largest_joint_change_deg"] - xp1["joint_change_deg"]) < 1e-9
    assert override.actor_user_id == world.users["operator"].id
    listed = ok(client.get(f"/api/v1/robots/{world.robots['A'].id}/programs",
                           headers=world.auth("viewer")))["items"]  # fmt: skip
    assert [(p["max_joint_change_deg"], p["joint_change_override"]) for p in listed] == [(16, True)]

    # another version turns XP1 by ~31 deg: past the program's own 16 deg, a 409 naming the
    # target, the program kept as it was; a larger limit on the recompensation, audited
    activate_version(client, world, results[1])
    url, op = f"/api/v1/programs/{out['id']}/recompensate", world.auth("operator")
    problem = assert_problem(client.post(url, headers=op), 409, "path.program_id")
    assert "target XP1: compensated, joint 4 turns 30." in problem["detail"], problem
    assert "the limit is 16 deg" in problem["detail"]
    kept = ok(client.get(f"/api/v1/programs/{out['id']}", headers=op))
    assert kept["stale"] is True and kept["compensated"] == out_text(client, out["id"], op)
    again = ok(client.post(f"{url}?max_joint_change_deg=35", headers=op))
    assert again["stale"] is False and again["max_joint_change_deg"] == 35
    entries = _audit(db)
    assert [e.action for e in entries[-2:]] == [
        "compensated_program.recompensate",
        "compensated_program.joint_change_override",
    ]
    assert entries[-2].details["max_joint_change_deg"] == 35
    assert entries[-1].details["max_joint_change_deg"] == 35
    assert 30 < entries[-1].details["largest_joint_change_deg"] < 31


def out_text(client: TestClient, program_id: int, headers: dict[str, str]) -> str:
    r = client.get(f"/api/v1/programs/{program_id}/download", headers=headers)
    assert r.status_code == 200, r.text
    return r.content.decode()


@pytest.mark.usefixtures("near_singular")
def test_the_override_in_a_json_body_and_a_limit_below_the_change(
    client: TestClient, world: World, db: Session, results: list[dict[str, Any]]
) -> None:
    activate_version(client, world, results[0])
    text, _ = program("krl", results[0])
    url = f"/api/v1/robots/{world.robots['A'].id}/programs"
    op = world.auth("operator")
    body = {"text": text, "name": "SEAM.dat", "max_joint_change_deg": 10}
    problem = assert_problem(client.post(url, json=body, headers=op), 422, "body.text")
    assert "the limit is 10 deg" in problem["detail"]
    made = ok(client.post(url, json=body | {"max_joint_change_deg": 20}, headers=op))
    assert made["max_joint_change_deg"] == 20 and made["joint_change_override"] is True
    # in the query with a JSON body: refused, naming where it goes
    r = client.post(f"{url}?max_joint_change_deg=20", json=body, headers=op)
    assert_problem(r, 422, "query.max_joint_change_deg")


def test_a_program_within_the_default_is_stored_without_override(
    client: TestClient, world: World, db: Session, results: list[dict[str, Any]]
) -> None:
    activate_version(client, world, results[0])
    text, _ = program("krl", results[0])
    out = ok(upload_text(client, world, text, "name=SEAM.dat"))
    assert out["max_joint_change_deg"] == 5 and out["joint_change_override"] is False
    assert all(t["joint_change_deg"] < 1 for t in out["targets"])
    assert [e.action for e in _audit(db)] == ["compensated_program.create"]
    # a stricter limit is no override, and is kept
    stricter = ok(upload_text(client, world, text, "name=SEAM.dat&max_joint_change_deg=1"))
    assert stricter["max_joint_change_deg"] == 1 and stricter["joint_change_override"] is False


@pytest.mark.parametrize("bad", ["0", "-1", "361", "nan", "inf", "lots"])
def test_a_limit_outside_its_range_is_refused_naming_the_field(
    client: TestClient, world: World, db: Session, results: list[dict[str, Any]], bad: str
) -> None:
    activate_version(client, world, results[0])
    text, _ = program("krl", results[0])
    assert_problem(
        upload_text(client, world, text, f"name=SEAM.dat&max_joint_change_deg={bad}"),
        422,
        "query.max_joint_change_deg",
    )
    body = {"text": text, "name": "SEAM.dat", "max_joint_change_deg": bad}
    r = client.post(f"/api/v1/robots/{world.robots['A'].id}/programs", json=body,
                    headers=world.auth("operator"))  # fmt: skip
    assert_problem(r, 422, "body.max_joint_change_deg")
    assert db.scalar(select(CompensatedProgram.id)) is None
