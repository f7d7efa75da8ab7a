"""Controller programs through the API, on SQLite and PostgreSQL (the conftest's backends): an
ABB RAPID module, a KUKA KRL data list (with CRLF line endings) and a UR script are uploaded,
compensated with the active version and stored; the download is the library's compensated
text byte for byte, differing from the source only on the target lines, and the source comes
back as it was sent. Activating another version makes a program stale; recompensating it
rewrites its targets with the new version's values (audited). A program the parser or the
robot refuses is a 422 naming the line and the column, and nothing is stored.

Arranged: noise-free calibrations of virtual robots with geometric errors (so the calibrated
model is the true robot and the residuals are at round-off), posted as versions of robot A:
the service takes a version's robot model from its result; the test programs are written from
that model's nominal joints, so every target is reachable on a known branch.
"""

from __future__ import annotations

import re
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

import multical
from app.models import AuditEntry
from multical.compensation import compensate_program
from tests.app.programs.controllers import (
    FILE_NAMES,
    MODELS,
    activate_version,
    calibrated,
    changed_lines,
    program,
    upload_text,
)
from tests.support.api import assert_problem, ok
from tests.support.world import World


@pytest.fixture(scope="module")
def results() -> dict[str, list[dict[str, Any]]]:
    """Per format its robot's calibration(s): RAPID's robot twice (two error draws)."""
    return {
        fmt: [calibrated(model, seed) for seed in ((3, 5) if fmt == "rapid" else (3,))]
        for fmt, model in MODELS.items()
    }


def _listed(client: TestClient, world: World) -> dict[str, Any]:
    url = f"/api/v1/robots/{world.robots['A'].id}/programs"
    return dict(ok(client.get(url, headers=world.auth("viewer"))))


@pytest.mark.parametrize("fmt", ["rapid", "krl", "urscript"])
def test_a_program_is_compensated_stored_and_downloaded(
    client: TestClient, world: World, results: dict[str, list[dict[str, Any]]], fmt: str
) -> None:
    result = results[fmt][0]
    v1 = activate_version(client, world, result)
    text, target_lines = program(fmt, result)
    if fmt == "krl":
        text = text.replace("\n", "\r\n")  # a file from a Windows controller PC
    name = FILE_NAMES[fmt]
    r = upload_text(client, world, text, f"name={name}")  # the format from the extension
    assert r.status_code == 201, r.text
    out = r.json()
    assert (out["kind"], out["name"], out["parameter_version_id"]) == (fmt, name, v1)
    assert out["parameter_version"] == 1 and out["stale"] is False
    assert out["n_targets"] == out["n_reachable"] == len(out["targets"]) >= len(target_lines)
    assert {t["line"] for t in out["targets"]} == target_lines
    assert all(t["reachable"] and t["residual_mm"] < 1e-6 for t in out["targets"])
    assert out["max_residual_mm"] == max(t["residual_mm"] for t in out["targets"])

    viewer = world.auth("viewer")
    down = client.get(f"/api/v1/programs/{out['id']}/download", headers=viewer)
    assert down.status_code == 200 and down.headers["content-type"].startswith("text/plain")
    assert f'filename="{name}"' in down.headers["content-disposition"]
    lib = multical.load_result(result)
    expected = compensate_program(text, fmt, lib, lib.nominal).text  # type: ignore[arg-type]
    assert down.content == expected.encode("utf-8")
    assert changed_lines(text, down.content.decode("utf-8")) == target_lines
    source = client.get(f"/api/v1/programs/{out['id']}/source", headers=viewer)
    assert source.content == text.encode("utf-8")
    detail = ok(client.get(f"/api/v1/programs/{out['id']}", headers=viewer))
    assert detail["compensated"] == expected and detail["source"] == text
    assert [p["id"] for p in _listed(client, world)["items"]] == [out["id"]]


def test_a_stale_program_is_recompensated_with_the_new_values(
    client: TestClient, world: World, db: Session, results: dict[str, list[dict[str, Any]]]
) -> None:
    first, second = results["rapid"]
    v1 = activate_version(client, world, first)
    text, target_lines = program("rapid", first)
    made = upload_text(client, world, text, "name=cell4&format=rapid")  # no extension: given
    assert made.status_code == 201, made.text
    pid = made.json()["id"]
    viewer, op = world.auth("viewer"), world.auth("operator")
    before = client.get(f"/api/v1/programs/{pid}/download", headers=viewer)
    assert 'filename="cell4.mod"' in before.headers["content-disposition"]

    v2 = activate_version(client, world, second)
    listed = _listed(client, world)["items"][0]
    assert listed["stale"] is True
    assert listed["state"] == "STALE: made for version 1, active is version 2"
    again = ok(client.post(f"/api/v1/programs/{pid}/recompensate", headers=op))
    assert again["stale"] is False and again["parameter_version_id"] == v2
    assert again["kind"] == "rapid" and again["source"] == text
    after = client.get(f"/api/v1/programs/{pid}/download", headers=viewer).content.decode()
    lib = multical.load_result(second)
    assert after == compensate_program(text, "rapid", lib, lib.nominal).text
    # the other version's table moves every target, and nothing else
    assert changed_lines(before.content.decode(), after) == target_lines
    entries = db.scalars(
        select(AuditEntry).where(AuditEntry.entity_type == "compensated_program")
        .order_by(AuditEntry.id)
    ).all()  # fmt: skip
    assert [e.action for e in entries] == [
        "compensated_program.create",
        "compensated_program.recompensate",
    ]
    assert entries[0].details["kind"] == "rapid"
    assert entries[1].details["previous_version_id"] == v1
    assert entries[1].details["parameter_version_id"] == v2


@pytest.mark.parametrize(
    ("fmt", "old", "new", "where"),
    [
        ("rapid", r"MoveL pWeld1,", "MoveL Offs(pWeld1,0,0,10),", "line 15, column 15:"),
        ("krl", r",Y ", ",Y abc", "line 7, column 24:"),
        ("urscript", r"approach = p\[[^,]+", "approach = p[3.5", "line 6, column 3: target"),
    ],
)
def test_a_refused_program_names_line_and_column_and_is_not_stored(
    client: TestClient,
    world: World,
    results: dict[str, list[dict[str, Any]]],
    fmt: str,
    old: str,
    new: str,
    where: str,
) -> None:
    activate_version(client, world, results[fmt][0])
    text, _ = program(fmt, results[fmt][0])
    bad = re.sub(old, new, text, count=1)
    assert bad != text
    problem = assert_problem(
        upload_text(client, world, bad, f"name={FILE_NAMES[fmt]}"), 422, "body"
    )
    assert where in problem["detail"], problem
    # the same through the dashboard's JSON body
    body = {"text": bad, "name": "p", "format": fmt}
    r = client.post(
        f"/api/v1/robots/{world.robots['A'].id}/programs", json=body,
        headers=world.auth("operator"),
    )  # fmt: skip
    assert where in assert_problem(r, 422, "body.text")["detail"]
    assert _listed(client, world)["total"] == 0


def test_requests_the_service_refuses(
    client: TestClient, world: World, results: dict[str, list[dict[str, Any]]]
) -> None:
    text, _ = program("urscript", results["urscript"][0])
    problem = assert_problem(
        upload_text(client, world, text, "name=a.script"), 409, "path.robot_id"
    )
    assert "no active parameter version" in problem["detail"]
    activate_version(client, world, results["urscript"][0])
    assert (
        "extension"
        in assert_problem(upload_text(client, world, text, "name=seam.txt"), 422, "query.format")[
            "detail"
        ]
    )
    assert_problem(upload_text(client, world, text, "format=urscript"), 422, "query.name")
    assert_problem(upload_text(client, world, text, "name=a&format=vplus"), 422, "query.format")
    assert_problem(upload_text(client, world, "  \n", "name=a.script"), 422, "body")
    r = client.post(
        f"/api/v1/robots/{world.robots['A'].id}/programs?name=a.script",
        content=b"def p():\n  x = \xff\nend\n",
        headers=world.auth("operator") | {"Content-Type": "text/plain"},
    )
    assert "line 2: the program is not UTF-8" in assert_problem(r, 422, "body")["detail"]
    url = f"/api/v1/robots/{world.robots['A'].id}/programs"
    op = world.auth("operator")
    assert_problem(client.post(url, json={"text": text, "name": "a"}, headers=op), 422,
                   "body.format")  # fmt: skip
    assert_problem(client.post(url + "?name=a.script", json={"text": text, "name": "a.script"},
                               headers=op), 422, "query.name")  # fmt: skip
    assert_problem(client.post(url, json={"text": text, "name": "a.script", "version_id": 99999},
                               headers=op), 404, "body.version_id")  # fmt: skip
    assert_problem(
        client.post(url, content="x", headers=op | {"Content-Type": "text/csv"}),
        415,
        "header.Content-Type",
    )
    viewer = world.auth("viewer") | {"Content-Type": "text/plain"}
    assert_problem(client.post(url + "?name=a.script", content=text, headers=viewer), 403)
    assert_problem(
        client.post("/api/v1/robots/99999/programs?name=a.script", content=text,
                    headers=op | {"Content-Type": "text/plain"}), 404, "path.robot_id",
    )  # fmt: skip
    assert _listed(client, world)["total"] == 0
    made = ok(client.post(url, json={"text": text, "name": "a.script"}, headers=op))
    assert made["kind"] == "urscript" and made["parameter_version"] == 1
    assert_problem(client.get("/api/v1/programs/99999/download", headers=op), 404,
                   "path.program_id")  # fmt: skip
