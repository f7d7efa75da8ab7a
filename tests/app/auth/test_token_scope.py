"""API token scopes, on SQLite and PostgreSQL (the conftest's backends): a programming token,
made by an operator for an offline-programming system, reads the robots and their versions,
compensates targets and controller programs (audited as the token), and is refused (403
naming its scope) on every other route, whatever its user's role; a viewer cannot make one.
Migration 0012 gives the tokens stored before it the full scope.

Arranged: a noise-free calibration of a virtual ABB IRB 2600 as robot A's active version
(tests/app/programs/controllers.py); the target is that model's own TCP at known joints,
the RAPID module is written from its nominal joints, so every target is reachable.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, text
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.db import make_engine
from app.migrate import downgrade, upgrade
from app.models import ApiToken, AuditEntry
from tests.app.programs.controllers import FILE_NAMES, MODELS, calibrated, program
from tests.app.programs.targets import JOINTS_DEG, known_targets
from tests.support.api import assert_problem, ok
from tests.support.databases import BACKENDS, drop_database, new_database
from tests.support.world import World


@pytest.fixture(scope="module")
def result() -> dict[str, Any]:
    return calibrated(MODELS["rapid"], 3)


def _programming_token(client: TestClient, world: World, who: str = "operator") -> Any:
    body = {"name": "olp", "scope": "programming"}
    return ok(client.post("/api/v1/tokens", json=body, headers=world.auth(who)))


def _bearer(secret: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {secret}"}


def _activate(client: TestClient, world: World, result: dict[str, Any]) -> int:
    op = world.auth("operator")
    url = f"/api/v1/robots/{world.robots['A'].id}/parameter-versions"
    v = ok(client.post(url, json={"result": result}, headers=op))
    ok(client.post(f"/api/v1/parameter-versions/{v['id']}/activate", headers=op))
    return int(v["id"])


def test_a_programming_token_compensates_and_uploads_a_program(
    client: TestClient, world: World, db: Session, result: dict[str, Any]
) -> None:
    version_id = _activate(client, world, result)
    token = _programming_token(client, world)
    assert token["scope"] == "programming" and token["user_id"] == world.users["operator"].id
    olp = _bearer(token["token"])
    robot_id = world.robots["A"].id

    # what it reads to choose the robot and the version
    robots = ok(client.get("/api/v1/robots", headers=olp))["items"]
    assert robot_id in [r["id"] for r in robots]
    assert ok(client.get(f"/api/v1/robots/{robot_id}", headers=olp))["id"] == robot_id
    versions = ok(client.get(f"/api/v1/robots/{robot_id}/parameter-versions", headers=olp))
    assert [v["id"] for v in versions["items"]] == [version_id]

    targets = known_targets(result, JOINTS_DEG[1:])
    body = {"targets": targets, "version_id": version_id, "store": True, "name": "seam"}
    out = ok(client.post(f"/api/v1/robots/{robot_id}/compensate", json=body, headers=olp))
    assert out["n_reachable"] == out["n_targets"] == len(targets)
    assert out["program_id"] is not None

    text_rapid, _ = program("rapid", result)
    r = client.post(
        f"/api/v1/robots/{robot_id}/programs?name={FILE_NAMES['rapid']}",
        content=text_rapid.encode("utf-8"),
        headers=olp | {"Content-Type": "text/plain"},
    )
    assert r.status_code == 201, r.text
    uploaded = r.json()
    assert uploaded["parameter_version_id"] == version_id
    listed = ok(client.get(f"/api/v1/robots/{robot_id}/programs", headers=olp))["items"]
    assert {p["id"] for p in listed} == {out["program_id"], uploaded["id"]}
    down = client.get(f"/api/v1/programs/{uploaded['id']}/download", headers=olp)
    assert down.status_code == 200 and down.content != text_rapid.encode("utf-8")
    again = client.post(f"/api/v1/programs/{uploaded['id']}/recompensate", headers=olp)
    assert again.status_code == 200, again.text

    entries = list(
        db.scalars(
            select(AuditEntry)
            .where(AuditEntry.action == "compensated_program.create")
            .order_by(AuditEntry.id)
        )
    )
    as_token = {"id": token["id"], "name": "olp", "scope": "programming"}
    assert [(e.entity_id, e.actor_user_id) for e in entries] == [
        (out["program_id"], world.users["operator"].id),
        (uploaded["id"], world.users["operator"].id),
    ]
    assert [e.details["api_token"] for e in entries] == [as_token, as_token]


def test_a_full_tokens_actions_name_no_token(
    client: TestClient, world: World, db: Session, result: dict[str, Any]
) -> None:
    """A full token acts as its user: its entries name the user only, as before scopes."""
    _activate(client, world, result)
    url = f"/api/v1/robots/{world.robots['A'].id}/compensate"
    body = {"targets": known_targets(result, JOINTS_DEG[1:]), "store": True}
    ok(client.post(url, json=body, headers=world.auth("operator")))
    entry = db.scalars(
        select(AuditEntry).where(AuditEntry.action == "compensated_program.create")
    ).one()
    assert "api_token" not in entry.details


REFUSED = [
    ("PATCH", "/api/v1/robots/{robot_id}", {"name": "renamed", "reason": "olp"}),
    ("POST", "/api/v1/recalibrations/1/approve", {}),
    ("POST", "/api/v1/parameter-versions/1/activate", {}),
    ("POST", "/api/v1/sessions", {}),
    ("GET", "/api/v1/sessions", None),
    ("GET", "/api/v1/users", None),
    ("POST", "/api/v1/tokens", {"name": "another"}),
    ("GET", "/api/v1/tokens", None),
    ("GET", "/api/v1/auth/me", None),
    ("GET", "/api/v1/audit", None),
]


@pytest.mark.parametrize("who", ["operator", "admin"])
def test_a_programming_token_is_refused_everywhere_else(
    client: TestClient, world: World, who: str
) -> None:
    """Refused for its scope, though its user's role allows each of these (an admin's: all
    of them): the same user's full token is not refused."""
    olp = _bearer(_programming_token(client, world, who)["token"])
    robot_id = world.robots["A"].id
    for method, path, body in REFUSED:
        url = path.replace("{robot_id}", str(robot_id))
        r = client.request(method, url, json=body, headers=olp)
        problem = assert_problem(r, 403, "header.Authorization")
        assert "programming scope" in problem["detail"], (method, path, problem)
        assert "compensate" in problem["detail"]
    patch = REFUSED[0]
    url = patch[1].replace("{robot_id}", str(robot_id))
    full = client.request(patch[0], url, json=patch[2], headers=world.auth("admin"))
    assert full.status_code == 200, full.text


def test_a_viewer_cannot_make_a_programming_token(client: TestClient, world: World) -> None:
    body = {"name": "olp", "scope": "programming"}
    r = client.post("/api/v1/tokens", json=body, headers=world.auth("viewer"))
    assert "viewer" in assert_problem(r, 403, "body.scope")["detail"]
    full = ok(client.post("/api/v1/tokens", json={"name": "ci"}, headers=world.auth("viewer")))
    assert full["scope"] == "full"
    r = client.post(
        "/api/v1/tokens", json={"name": "x", "scope": "root"}, headers=world.auth("viewer")
    )
    assert_problem(r, 422, "body.scope")


def test_a_demoted_users_programming_token_no_longer_compensates(
    client: TestClient, world: World, result: dict[str, Any]
) -> None:
    """The scope narrows the user's role, never widens it: demoted to viewer, the token
    still reads but compensates no more."""
    _activate(client, world, result)
    olp = _bearer(_programming_token(client, world)["token"])
    uid = world.users["operator"].id
    ok(client.patch(f"/api/v1/users/{uid}", json={"role": "viewer"}, headers=world.auth("admin")))
    robot_id = world.robots["A"].id
    ok(client.get(f"/api/v1/robots/{robot_id}", headers=olp))
    body = {"targets": known_targets(result, JOINTS_DEG[1:])}
    r = client.post(f"/api/v1/robots/{robot_id}/compensate", json=body, headers=olp)
    assert "needs the operator role" in assert_problem(r, 403, "header.Authorization")["detail"]


@pytest.mark.parametrize("backend", BACKENDS)
def test_migration_0012_keeps_stored_tokens_full(backend: str, tmp_path: Path) -> None:
    """A token stored before 0012 has the full scope after it; a scope other than full or
    programming is refused by the database; down and up again keeps the tokens."""
    url = new_database(backend, tmp_path)
    engine = make_engine(url, pool_size=1)
    try:
        upgrade(url)
        downgrade(url, "0011")
        with engine.begin() as conn:
            conn.execute(
                text(
                    "INSERT INTO users (id, username, password_hash, role, is_active, "
                    "created_at) VALUES (1, 'op', 'x', 'operator', :t, CURRENT_TIMESTAMP)"
                ),
                {"t": True},
            )
            conn.execute(
                text(
                    "INSERT INTO api_tokens (id, user_id, name, token_hash, prefix, created_at) "
                    "VALUES (1, 1, 'ci', :h, 'mco_abc', CURRENT_TIMESTAMP)"
                ),
                {"h": "0" * 64},
            )
        upgrade(url)
        with Session(engine) as db:
            assert db.get_one(ApiToken, 1).scope == "full"
        with pytest.raises(IntegrityError), engine.begin() as conn:
            conn.execute(text("UPDATE api_tokens SET scope = 'root' WHERE id = 1"))
        with engine.begin() as conn:
            conn.execute(text("UPDATE api_tokens SET scope = 'programming' WHERE id = 1"))
        downgrade(url, "0011")
        upgrade(url)
        with Session(engine) as db:
            assert db.get_one(ApiToken, 1).scope == "full"
    finally:
        engine.dispose()
        drop_database(url)
