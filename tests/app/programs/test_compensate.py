"""Compensation through the API, on SQLite and PostgreSQL (the conftest's backends): JSON and
CSV bodies, refusals naming the field (for CSV the line and the column), the version it was
computed for, stored programs turning stale when another version is activated (computed,
not stored) and current again when recompensated (audited), and the gateway status carrying
the active version.

Arranged: two calibrations of simulated TX90 sessions (different seeds: different tables)
as versions 1 and 2 of robot A; targets are the calibrated model's own TCP at known joints,
so the joints the service answers must reach them (residual at round-off) and, seeded with
those joints, be them.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

import multical
from app.errors import ProblemError
from app.models import AuditEntry, CompensatedProgram
from app.programs import compute, service
from app.programs.schemas import MAX_TARGETS
from multical.compensation.targets import target_frames
from multical.export.urdf import rpy_from_R
from tests.app.programs.targets import JOINTS_DEG, calibrations, known_targets
from tests.support.api import assert_problem, ok
from tests.support.world import World


@pytest.fixture(scope="module")
def results() -> list[dict[str, Any]]:
    return calibrations()


def _version(client: TestClient, world: World, result: dict[str, Any], activate: bool) -> int:
    op = world.auth("operator")
    url = f"/api/v1/robots/{world.robots['A'].id}/parameter-versions"
    v = ok(client.post(url, json={"result": result}, headers=op))
    if activate:
        ok(client.post(f"/api/v1/parameter-versions/{v['id']}/activate", headers=op))
    return int(v["id"])


def _url(world: World, tail: str = "compensate") -> str:
    return f"/api/v1/robots/{world.robots['A'].id}/{tail}"


def test_without_an_active_version_it_is_a_409(client: TestClient, world: World) -> None:
    body = {"targets": [{"x_mm": 600, "y_mm": 0, "z_mm": 500}]}
    r = client.post(_url(world), json=body, headers=world.auth("operator"))
    problem = assert_problem(r, 409, "path.robot_id")
    assert "no active parameter version" in problem["detail"]


def test_json_targets_are_reached_with_the_active_version(
    client: TestClient, world: World, results: list[dict[str, Any]]
) -> None:
    v1 = _version(client, world, results[0], activate=True)
    _version(client, world, results[1], activate=False)
    targets = known_targets(results[0], JOINTS_DEG)
    targets.append({"name": "far", "x_mm": 5000, "y_mm": 0, "z_mm": 0})
    out = ok(client.post(_url(world), json={"targets": targets}, headers=world.auth("operator")))
    assert out["parameter_version_id"] == v1 and out["parameter_version"] == 1
    assert out["n_targets"] == 3 and out["n_reachable"] == 2 and out["program_id"] is None
    for answer, q in zip(out["targets"], JOINTS_DEG, strict=False):
        assert answer["reachable"] is True and answer["residual_mm"] < 1e-6
        assert answer["joints_deg"] == pytest.approx(q, abs=1e-6)
    far = out["targets"][2]
    assert far == {"name": "far", "reachable": False, "joints_deg": None, "x_mm": None,
                   "y_mm": None, "z_mm": None, "roll_deg": None, "pitch_deg": None,
                   "yaw_deg": None, "residual_mm": None}  # fmt: skip
    # the corrected target: the nominal model's TCP at those joints, so a nominal
    # controller's own IK lands on them
    lib = multical.load_result(results[0])
    T_nominal = multical.kinematics.mdh.fk_pose(
        lib.rod.tcp_mdh(lib.nominal.mdh), np.deg2rad(JOINTS_DEG[:1])
    )[0]
    first = out["targets"][0]
    assert [first["x_mm"], first["y_mm"], first["z_mm"]] == pytest.approx(
        T_nominal[:3, 3], abs=1e-6
    )
    assert out["max_residual_mm"] == max(t["residual_mm"] for t in out["targets"][:2])


def test_a_given_version_and_csv_with_orientation(
    client: TestClient, world: World, results: list[dict[str, Any]]
) -> None:
    _version(client, world, results[0], activate=True)
    v2 = _version(client, world, results[1], activate=False)
    lib = multical.load_result(results[1])
    q = np.deg2rad(JOINTS_DEG[1])
    T = multical.kinematics.mdh.fk_pose(lib.tcp_mdh, q[None])[0]
    rpy = np.rad2deg(rpy_from_R(T[:3, :3]))
    np.testing.assert_allclose(target_frames(T[None, :3, 3], np.deg2rad(rpy)[None])[0], T)
    p = lib.model_tcp_mm(q[None])[0]
    head = "name,x_mm,y_mm,z_mm,roll_deg,pitch_deg,yaw_deg," + ",".join(
        f"j{i}_deg" for i in range(1, 7)
    )
    line = ",".join(["a", *(f"{v:.9f}" for v in (*p, *rpy, *JOINTS_DEG[1]))])
    r = client.post(
        _url(world) + f"?version_id={v2}",
        content=f"{head}\n{line}\n",
        headers=world.auth("operator") | {"Content-Type": "text/csv"},
    )
    out = ok(r)
    assert out["parameter_version_id"] == v2 and out["parameter_version"] == 2
    answer = out["targets"][0]
    assert answer["name"] == "a" and answer["residual_mm"] < 1e-5
    assert answer["joints_deg"] == pytest.approx(JOINTS_DEG[1], abs=1e-5)


@pytest.mark.parametrize(
    ("csv_text", "field", "words"),
    [
        ("x_mm,y_mm\n1,2\n", "body.line[1].z_mm", "needs x_mm,y_mm,z_mm"),
        ("x_mm,y_mm,z_mm,w\n1,2,3,4\n", "body.line[1].w", "unknown column"),
        ("x_mm,y_mm,z_mm,roll_deg\n1,2,3,4\n", "body.line[1].pitch_deg", "together"),
        ("x_mm,y_mm,z_mm\n1,2,3\n4,abc,6\n", "body.line[3].y_mm", "'abc' is not a number"),
        ("x_mm,y_mm,z_mm\n1,2,3\n4,5\n", "body.line[3].z_mm", "2 values for 3 columns"),
        ("x_mm,y_mm,z_mm\n1,2,nan\n", "body.line[2].z_mm", "finite"),
        ("x_mm,y_mm,z_mm\n1,2,1e9\n", "body.line[2].z_mm", "less than or equal"),
        ("x_mm,y_mm,z_mm\n", "body", "no target"),
        # a lone CR ends a line (it was csv.Error, a 500: found by the fuzz test)
        ("\r\u00bb", "body", "the CSV is empty"),
        ("x_mm,y_mm,z_mm\r1,2,3\r4,abc,6\r", "body.line[3].y_mm", "'abc' is not a number"),
        # a field over the csv reader's size limit (also csv.Error)
        ('x_mm,y_mm,z_mm\n"' + "1" * 200_000 + '",2,3\n', "body", "line 2: the CSV cannot"),
    ],
)
def test_csv_refusals_name_line_and_column(
    client: TestClient, world: World, csv_text: str, field: str, words: str
) -> None:
    headers = world.auth("operator") | {"Content-Type": "text/csv"}
    problem = assert_problem(
        client.post(_url(world), content=csv_text, headers=headers), 422, field
    )
    assert words in problem["detail"], problem


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({}, "body.targets"),
        ({"targets": []}, "body.targets"),
        ({"targets": [{"x_mm": 1, "y_mm": 2}]}, "body.targets[0].z_mm"),
        ({"targets": [{"x_mm": 1, "y_mm": 2, "z_mm": "a"}]}, "body.targets[0].z_mm"),
        ({"targets": [{"x_mm": 1, "y_mm": 2, "z_mm": 3, "roll_deg": 5}]}, "body.targets[0]"),
        ({"targets": [{"x_mm": 1, "y_mm": 2, "z_mm": 3, "speed": 5}]}, "body.targets[0].speed"),
        ({"targets": [{"x_mm": 1, "y_mm": 2, "z_mm": 3}], "version_id": 0}, "body.version_id"),
        ({"targets": [{"x_mm": 1, "y_mm": 2, "z_mm": 3}] * (MAX_TARGETS + 1)}, "body.targets"),
    ],
)
def test_json_refusals_name_the_field(
    client: TestClient, world: World, body: dict[str, Any], field: str
) -> None:
    assert_problem(client.post(_url(world), json=body, headers=world.auth("operator")), 422, field)


def test_refusals_that_need_the_robot(
    client: TestClient, world: World, results: list[dict[str, Any]]
) -> None:
    _version(client, world, results[0], activate=True)
    op = world.auth("operator")
    seed5 = {"targets": [{"x_mm": 600, "y_mm": 0, "z_mm": 500, "seed_joints_deg": [0] * 5}]}
    problem = assert_problem(
        client.post(_url(world), json=seed5, headers=op), 422, "body.targets[0].seed_joints_deg"
    )
    assert "the robot has 6" in problem["detail"]
    other = ok(client.post(
        f"/api/v1/robots/{world.robots['B'].id}/parameter-versions",
        json={"result": results[1]}, headers=op,
    ))["id"]  # fmt: skip
    one = {"targets": [{"x_mm": 600, "y_mm": 0, "z_mm": 500}]}
    problem = assert_problem(
        client.post(_url(world), json=one | {"version_id": other}, headers=op),
        422,
        "body.version_id",
    )
    assert f"belongs to robot {world.robots['B'].id}" in problem["detail"]
    assert_problem(client.post(_url(world), json=one | {"version_id": 99999}, headers=op), 404,
                   "body.version_id")  # fmt: skip
    assert_problem(
        client.post("/api/v1/robots/99999/compensate", json=one, headers=op), 404, "path.robot_id"
    )
    r = client.post(_url(world), content="x", headers=op | {"Content-Type": "text/plain"})
    assert_problem(r, 415, "header.Content-Type")
    r = client.post(_url(world) + "?store=true", json=one, headers=op)
    assert_problem(r, 422, "query.store")
    assert_problem(client.post(_url(world), json=one, headers=world.auth("viewer")), 403)


def test_stored_programs_turn_stale_and_are_recompensated(
    client: TestClient, world: World, db: Session, results: list[dict[str, Any]]
) -> None:
    op, viewer, gw = world.auth("operator"), world.auth("viewer"), world.auth("A")
    v1 = _version(client, world, results[0], activate=True)
    assert ok(client.get("/api/v1/gateway/status", headers=gw))["parameter_version_id"] == v1
    assert (
        ok(client.get("/api/v1/gateway/status", headers=world.auth("B")))["parameter_version_id"]
        is None
    )
    body = {"targets": known_targets(results[0], JOINTS_DEG), "store": True, "name": "weld seam 1"}
    made = ok(client.post(_url(world), json=body, headers=op))
    pid = made["program_id"]
    listed = ok(client.get(_url(world, "programs"), headers=viewer))
    assert listed["total"] == 1
    first = listed["items"][0]
    assert (first["id"], first["name"], first["kind"], first["parameter_version_id"]) == (
        pid,
        "weld seam 1",
        "targets",
        v1,
    )
    assert first["stale"] is False and first["state"] == "current"
    detail = ok(client.get(f"/api/v1/programs/{pid}", headers=viewer))
    assert json.loads(detail["compensated"]) == made["targets"]
    assert [t["name"] for t in json.loads(detail["source"])["targets"]] == ["p0", "p1"]

    v2 = _version(client, world, results[1], activate=True)  # the activation: nothing else
    assert ok(client.get("/api/v1/gateway/status", headers=gw))["parameter_version_id"] == v2
    beat = client.post("/api/v1/gateway/heartbeat", json={"state": "idle"}, headers=gw)
    assert ok(beat)["parameter_version_id"] == v2  # the heartbeat answers the same status
    stale = ok(client.get(_url(world, "programs"), headers=viewer))["items"][0]
    assert stale["stale"] is True and stale["active_parameter_version_id"] == v2
    assert stale["state"] == "STALE: made for version 1, active is version 2"
    assert_problem(client.post(f"/api/v1/programs/{pid}/recompensate", headers=viewer), 403)

    again = ok(client.post(f"/api/v1/programs/{pid}/recompensate", headers=op))
    assert again["stale"] is False and again["parameter_version_id"] == v2
    assert again["state"] == "current"
    # the same targets with version 2's table: other joints (the tables differ), reached
    new = json.loads(again["compensated"])
    assert all(t["residual_mm"] < 1e-6 for t in new)
    assert new[0]["joints_deg"] != pytest.approx(made["targets"][0]["joints_deg"], abs=1e-6)
    entries = db.scalars(
        select(AuditEntry).where(AuditEntry.entity_type == "compensated_program")
        .order_by(AuditEntry.id)
    ).all()  # fmt: skip
    assert [e.action for e in entries] == [
        "compensated_program.create",
        "compensated_program.recompensate",
    ]
    assert entries[1].details["previous_version_id"] == v1
    assert entries[1].details["parameter_version_id"] == v2
    assert entries[1].actor_user_id == world.users["operator"].id
    # current already: answered as it is, nothing audited
    ok(client.post(f"/api/v1/programs/{pid}/recompensate", headers=op))
    assert db.scalar(
        select(AuditEntry.id).where(AuditEntry.action == "compensated_program.recompensate")
        .order_by(AuditEntry.id.desc())
    ) == entries[1].id  # fmt: skip
    assert_problem(client.get("/api/v1/programs/99999", headers=viewer), 404, "path.program_id")


def test_an_activation_during_a_recompensation_is_refused(
    client: TestClient, world: World, db: Session, results: list[dict[str, Any]]
) -> None:
    """The recompensation is planned with the active version, computed outside any session,
    then stored: if another version was activated meanwhile, storing it is refused."""
    op = world.auth("operator")
    _version(client, world, results[0], activate=True)
    body = {"targets": known_targets(results[0], JOINTS_DEG[:1]), "store": True}
    pid = ok(client.post(_url(world), json=body, headers=op))["program_id"]
    _version(client, world, results[1], activate=True)
    plan = service.plan_recompensation(db, db.get_one(CompensatedProgram, pid))
    assert plan is not None
    out = compute.compute(plan.basis, plan.targets)
    _version(client, world, results[0], activate=True)  # version 3, while it was computed
    with pytest.raises(ProblemError, match="recompensate it again") as refused:
        service.apply_recompensation(db, plan, out, world.users["operator"])
    assert refused.value.status == 409
    listed = ok(client.get(_url(world, "programs"), headers=world.auth("viewer")))["items"]
    assert listed[0]["state"] == "STALE: made for version 1, active is version 3"
