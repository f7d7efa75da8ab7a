"""A controller program's joint targets through the API, on SQLite and PostgreSQL (the
conftest's backends): uploaded as taught (the default) they stay byte for byte; read as nominal
(``joint_targets``) they are compensated, and only their lines differ from the as-taught
download. The mode is stored with the program: a recompensation with a newer version reads the
joint targets as they were read at the upload (audited). A mode other than the two is a 422
naming its parameter; migration 0013 gives the programs stored before it the as-taught mode.

Arranged: two noise-free calibrations of a virtual ABB IRB 2600 (two error draws) as versions
of robot A (tests/app/programs/controllers.py); the RAPID module with its jointtargets is the
library tests' (tests/compensation/programs_support.py), written from the nominal model, so
every target is reachable on a known branch.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, text
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

import multical
from app.migrate import downgrade, upgrade
from app.models import AuditEntry, CompensatedProgram, ParameterVersion
from app.viewer import program_targets
from multical.compensation import compensate_program
from tests.app.programs.controllers import (
    MODELS,
    activate_version,
    calibrated,
    changed_lines,
    upload_text,
)
from tests.compensation import programs_support as ps
from tests.support.api import assert_problem, ok
from tests.support.databases import BACKENDS
from tests.support.migrations import migrated_cell
from tests.support.world import World

JOINT_NAMES = set(ps.RAPID_JOINTS)  # jHome, jWeld and the inline MoveAbsJ


@pytest.fixture(scope="module")
def results() -> list[dict[str, Any]]:
    """The RAPID robot calibrated twice (two error draws: two versions' tables)."""
    return [calibrated(MODELS["rapid"], seed) for seed in (3, 5)]


def _download(client: TestClient, world: World, program_id: int) -> str:
    r = client.get(f"/api/v1/programs/{program_id}/download", headers=world.auth("viewer"))
    assert r.status_code == 200, r.text
    return r.content.decode("utf-8")


def _joint_lines(source: str) -> set[int]:
    """The module's lines holding joint values, found by the test's own pattern."""
    pattern = r"jointtarget \w+ :=|MoveAbsJ \[\["
    return {i for i, line in enumerate(source.splitlines(), 1) if re.search(pattern, line)}


def _library(result: dict[str, Any], source: str, mode: str) -> str:
    lib = multical.load_result(result)
    return compensate_program(source, "rapid", lib, lib.nominal, joint_targets=mode).text  # type: ignore[arg-type]


def test_joint_targets_as_taught_are_kept_and_as_nominal_compensated(
    client: TestClient, world: World, results: list[dict[str, Any]]
) -> None:
    first = results[0]
    activate_version(client, world, first)
    source = ps.rapid_joint_program(multical.load_result(first))
    joint_lines = _joint_lines(source)
    assert len(joint_lines) == 3

    taught = upload_text(client, world, source, "name=Seam.mod")  # the default
    assert taught.status_code == 201, taught.text
    taught_out = taught.json()
    assert taught_out["joint_targets"] == "as-taught"
    assert not JOINT_NAMES & {t["name"] for t in taught_out["targets"]}
    taught_text = _download(client, world, taught_out["id"])
    assert taught_text == _library(first, source, "as-taught")
    # every joint line byte for byte: only the Cartesian targets' lines moved
    assert not changed_lines(source, taught_text) & joint_lines
    assert changed_lines(source, taught_text) == {t["line"] for t in taught_out["targets"]}

    nominal = upload_text(client, world, source, "name=Seam.mod&joint_targets=nominal")
    assert nominal.status_code == 201, nominal.text
    out = nominal.json()
    assert out["joint_targets"] == "nominal"
    names = {t["name"] for t in out["targets"]}
    assert names == {t["name"] for t in taught_out["targets"]} | JOINT_NAMES
    assert {t["line"] for t in out["targets"] if t["name"] in JOINT_NAMES} == joint_lines
    assert all(t["reachable"] and t["residual_mm"] < 1e-6 for t in out["targets"])
    # how far each target's joints moved: a calibration's few tenths of a degree
    assert all(0.01 < t["joint_change_deg"] < 1.0 for t in out["targets"]), out["targets"]
    assert out["n_targets"] == len(out["targets"]) == len(taught_out["targets"]) + 3
    nominal_text = _download(client, world, out["id"])
    assert nominal_text == _library(first, source, "nominal")
    # against the as-taught download, only the joint lines' numbers differ
    assert changed_lines(taught_text, nominal_text) == joint_lines
    for i in joint_lines:
        a, b = taught_text.splitlines()[i - 1], nominal_text.splitlines()[i - 1]
        assert re.sub(r"-?\d+(\.\d+)?", "#", a) == re.sub(r"-?\d+(\.\d+)?", "#", b), (a, b)

    # the JSON body (the dashboard's form) takes the same field
    r = client.post(
        f"/api/v1/robots/{world.robots['A'].id}/programs",
        json={"text": source, "name": "Seam.mod", "joint_targets": "nominal"},
        headers=world.auth("operator"),
    )
    assert r.status_code == 201, r.text
    assert r.json()["joint_targets"] == "nominal"
    detail = ok(client.get(f"/api/v1/programs/{r.json()['id']}", headers=world.auth("viewer")))
    assert detail["joint_targets"] == "nominal" and detail["compensated"] == nominal_text
    listed = ok(
        client.get(f"/api/v1/robots/{world.robots['A'].id}/programs", headers=world.auth("viewer"))
    )
    assert [p["joint_targets"] for p in listed["items"]] == ["nominal", "nominal", "as-taught"]


def test_the_view_and_the_robot_page_count_the_joint_targets_read_as_nominal(
    client: TestClient, world: World, db: Session, results: list[dict[str, Any]]
) -> None:
    # only the Cartesian targets were read for the 3D view's and the robot page's corrections
    first = results[0]
    activate_version(client, world, first)
    source = ps.rapid_joint_program(multical.load_result(first))
    answers = {}
    for mode in ("as-taught", "nominal"):
        r = upload_text(client, world, source, f"name=Seam.mod&joint_targets={mode}")
        assert r.status_code == 201, r.text
        answers[mode] = r.json()
    robot_id = world.robots["A"].id
    for mode, out in answers.items():
        shown = program_targets.load(db, robot_id, out["id"])
        assert shown is not None
        assert list(shown.points.names) == [t["name"] for t in out["targets"]], mode
        summary = program_targets.summaries(db, [out["id"]])[out["id"]]
        assert summary.max_correction_mm == shown.points.max_correction_mm
    nominal = program_targets.load(db, robot_id, answers["nominal"]["id"])
    assert nominal is not None and set(nominal.points.names) >= JOINT_NAMES
    at = [nominal.points.names.index(n) for n in JOINT_NAMES]
    assert (nominal.points.correction_mm[at] > 0.1).all()  # the version corrects them


def test_a_recompensation_keeps_the_nominal_mode(
    client: TestClient, world: World, db: Session, results: list[dict[str, Any]]
) -> None:
    first, second = results
    v1 = activate_version(client, world, first)
    source = ps.rapid_joint_program(multical.load_result(first))
    made = upload_text(client, world, source, "name=Seam.mod&joint_targets=nominal")
    assert made.status_code == 201, made.text
    pid = made.json()["id"]
    before = _download(client, world, pid)

    v2 = activate_version(client, world, second)
    again = ok(client.post(f"/api/v1/programs/{pid}/recompensate", headers=world.auth("operator")))
    assert again["parameter_version_id"] == v2 and again["stale"] is False
    assert again["joint_targets"] == "nominal"
    after = _download(client, world, pid)
    assert after == again["compensated"] == _library(second, source, "nominal")
    # the other version's table moves the joint targets too, not only the Cartesian ones
    assert _joint_lines(source) <= changed_lines(before, after)
    assert after != _library(second, source, "as-taught")

    entries = db.scalars(
        select(AuditEntry).where(AuditEntry.entity_type == "compensated_program")
        .order_by(AuditEntry.id)
    ).all()  # fmt: skip
    assert [(e.action, e.details["joint_targets"]) for e in entries] == [
        ("compensated_program.create", "nominal"),
        ("compensated_program.recompensate", "nominal"),
    ]
    assert entries[1].details["previous_version_id"] == v1


def test_a_joint_target_mode_other_than_the_two_is_refused(
    client: TestClient, world: World, results: list[dict[str, Any]]
) -> None:
    activate_version(client, world, results[0])
    source = ps.rapid_joint_program(multical.load_result(results[0]))
    r = upload_text(client, world, source, "name=Seam.mod&joint_targets=computed")
    problem = assert_problem(r, 422, "query.joint_targets")
    assert "'as-taught'" in problem["detail"] and "'nominal'" in problem["detail"], problem
    url = f"/api/v1/robots/{world.robots['A'].id}/programs"
    op = world.auth("operator")
    body = {"text": source, "name": "Seam.mod", "joint_targets": "offline"}
    problem = assert_problem(client.post(url, json=body, headers=op), 422, "body.joint_targets")
    assert "'as-taught'" in problem["detail"] and "'nominal'" in problem["detail"], problem
    # with a JSON body the mode goes in the body
    body["joint_targets"] = "nominal"
    r = client.post(url + "?joint_targets=nominal", json=body, headers=op)
    assert_problem(r, 422, "query.joint_targets")
    listed = ok(client.get(url, headers=world.auth("viewer")))
    assert listed["total"] == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_migration_0013_reads_stored_programs_as_taught(backend: str, tmp_path: Path) -> None:
    """A program stored before 0013 is as-taught after it (as it was compensated); a mode other
    than the two is refused by the database; down and up again keeps the program."""
    with migrated_cell(backend, tmp_path) as at:
        with Session(at.engine) as db:
            version = ParameterVersion(robot_id=at.robot_id, version=1, mdh=[], result={})
            db.add(version)
            db.commit()
            version_id = version.id
        downgrade(at.url, "0012")
        with at.engine.begin() as conn:
            conn.execute(
                text(
                    "INSERT INTO compensated_programs (id, robot_id, name, kind, "
                    "parameter_version_id, source, compensated, n_targets, n_reachable, "
                    "max_residual_mm, created_at) VALUES (1, :r, 'Seam.mod', 'rapid', :v, "
                    "'MODULE Seam', 'MODULE Seam', 5, 5, 0.001, CURRENT_TIMESTAMP)"
                ),
                {"r": at.robot_id, "v": version_id},
            )
        upgrade(at.url)
        with Session(at.engine) as db:
            assert db.get_one(CompensatedProgram, 1).joint_targets == "as-taught"
        with pytest.raises(IntegrityError), at.engine.begin() as conn:
            conn.execute(text("UPDATE compensated_programs SET joint_targets = 'offline'"))
        with at.engine.begin() as conn:
            conn.execute(text("UPDATE compensated_programs SET joint_targets = 'nominal'"))
        downgrade(at.url, "0012")
        upgrade(at.url)
        with Session(at.engine) as db:
            program = db.get_one(CompensatedProgram, 1)
            assert (program.joint_targets, program.source) == ("as-taught", "MODULE Seam")
