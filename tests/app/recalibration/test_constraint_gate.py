"""A point-constraint session through the service's gate (app/recalibration/constraints.py),
on both databases: uploaded for a robot over the REST API, its setting chosen by
cross-validation on the kept readings and identified by the solve task's own functions, its
candidate judged on the held-out readings (every 4th of each placement's socket) and
recorded with the levels, approved by the operator, active, and compensating targets. A
failed verdict is approved only by an admin's audited override. A bad document is refused
with the field named and nothing stored; the real Gen3 lite data set gives a candidate with
a sensible verdict.

The simulated truth (tests/support/constraints.py): the cell's TX90 with MDH errors on links
1-5, a two-socket fixture at three placements, noise-free (the candidate must put every
held-out ball in its socket; the failed verdict is judged on levels below round-off); the
refusals take it with 0.01 mm of seat error.

The solve is pure and takes seconds (200 fits of the cross-validation): each distinct input
is solved once per test process (``tests.support.uploaded.solve_once``) and stored by the
task's own ``store_solution`` in every test that needs it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import AuditEntry, CheckSet, ParameterVersion
from app.recalibration import compute, repository
from multical.identify.constraint_selection import SETTINGS
from tests.app.programs.targets import JOINTS_DEG, known_targets
from tests.support.api import assert_problem, login
from tests.support.constraints import simulated_document
from tests.support.tracker import simulated_document as tracker_document
from tests.support.uploaded import (
    activate_example,
    assert_recorded_verdict,
    assert_residual_rows,
    counts,
    robot_of_document,
    solve_once,
)
from tests.support.world import World

REALDATA = Path(__file__).resolve().parents[3] / ".." / "shared" / "realdata"
N_READINGS = 48  # 3 placements x 2 sockets x 8


def _upload(client: TestClient, world: World, doc: dict[str, Any], who: str = "operator") -> Any:
    return client.post(
        f"/api/v1/robots/{world.robots['A'].id}/constraint-sessions",
        json=doc,
        params={"note": "constraints, simulated"},
        headers=world.auth(who),
    )


def test_a_constraint_session_goes_upload_candidate_gate_approval_active(
    client: TestClient, world: World, db: Session
) -> None:
    robot = world.robots["A"]
    op = world.auth("operator")
    v1 = activate_example(client, world)
    r = _upload(client, world, simulated_document(noise_mm=0.0))
    assert r.status_code == 201, r.text
    up = r.json()
    assert (up["state"], up["source"], up["previous_version_id"]) == (
        "solving",
        "constraints",
        v1["id"],
    )
    assert up["next_action"].startswith(
        f"Choosing the setting: {len(SETTINGS)} settings by joint-space cross-validation"
    )
    ms = client.get(f"/api/v1/sessions/{up['session_id']}", headers=op).json()
    assert (ms["source"], ms["n_constraints"], ms["n_readings"]) == ("constraints", N_READINGS, 0)
    exported = client.get(f"/api/v1/sessions/{up['session_id']}/export", headers=op).json()
    assert exported["format"] == "multical.session/2" and "tracker" not in exported
    assert exported["constraints"] == simulated_document(noise_mm=0.0)["constraints"]

    solve_once(db, up["id"])
    rec = client.get(f"/api/v1/recalibrations/{up['id']}", headers=op).json()
    assert rec["state"] == "awaiting_approval", rec["reason"]
    val, verdict = rec["validation"], rec["verdict"]
    # the split: the 4th and 8th reading of each placement's socket (sockets alternate)
    assert val["held_out_readings"] == [16 * p + i for p in range(3) for i in (6, 7, 14, 15)]
    assert (val["n_readings"], val["n_held_out"]) == (36, 12)
    assert len(val["errors_after_mm"]) == len(val["errors_before_mm"]) == 12
    # the setting: chosen on the kept readings; noise-free, the free fit (any ridge biases)
    sel = val["selection"]
    assert sel["chosen"] == "plain" and set(sel["scores_mm"]) == set(SETTINGS)
    assert (sel["folds"], sel["n_folds"], sel["seeds"]) == ("joint-space", 5, [0, 1, 2, 3, 4])
    # the truth is recovered: every held-out ball in its fitted socket; the example version
    # (another robot's calibration) is far off
    assert val["after_max_mm"] < 1e-6 and val["residual_max_mm"] < 1e-6
    assert val["before_mean_mm"] > 0.1
    assert "distance of the model's predicted ball centre from its socket" in val["method"]
    # the verdict: recorded, with the levels and the numbers it rests on
    assert_recorded_verdict(verdict, val, robot)
    cand = db.get_one(ParameterVersion, rec["candidate_version_id"])
    assert cand.status == "candidate" and cand.session_id == up["session_id"]
    assert cand.note == f"point-constraint session {up['session_id']}"
    assert cand.result["format"] == "multical.result/1"
    assert cand.result["constraints_result"]["format"] == "multical.constraints-result/1"
    assert cand.result["constraints_setting"]["chosen"] == "plain"
    assert cand.result["T_base_W"] == db.get_one(ParameterVersion, v1["id"]).result["T_base_W"]
    assert any("carried over" in w for w in cand.result["warnings"])
    assert_problem(
        client.post(f"/api/v1/recalibrations/{up['id']}/revalidate", headers=op), 409, "path"
    )

    # the session page: the counts, the setting, the numbers against the levels, the verdict
    login(client, "operator")
    page = client.get(f"/sessions/{up['session_id']}")
    assert page.status_code == 200, page.text
    assert f'<span id="constraints-readings">{N_READINGS} readings</span>' in page.text
    assert "Setting <strong>plain</strong>, chosen by 5-fold joint-space" in page.text
    assert_residual_rows(page.text, "constraints", val)
    levels = page.text.split('id="constraints-levels">', 1)[1].split("</p>", 1)[0]
    assert (
        f"{robot.warning_level_mm:.3f} mm" in levels and f"{robot.alarm_level_mm:.3f} mm" in levels
    )
    assert "PASSED (validation)" in page.text and f'href="/jobs/{up["id"]}"' in page.text
    job = client.get(f"/jobs/{up['id']}")
    assert job.status_code == 200 and 'data-job-action="approve"' in job.text
    assert "from an uploaded point-constraint session" in job.text
    assert "positions done" not in job.text

    r = client.post(f"/api/v1/recalibrations/{up['id']}/approve", headers=op)
    assert r.status_code == 200, r.text
    assert r.json()["state"] == "active"
    db.expire_all()
    assert db.get_one(ParameterVersion, cand.id).status == "active"
    assert db.get_one(ParameterVersion, v1["id"]).status == "superseded"
    cs = db.scalars(
        select(CheckSet).where(CheckSet.robot_id == robot.id, CheckSet.is_current.is_(True))
    ).one()
    assert cs.parameter_version_id == cand.id and cs.baseline is None  # its first check
    # it compensates as any version: the calibrated model's own TCPs are reached
    targets = known_targets(cand.result, JOINTS_DEG)
    out = client.post(
        f"/api/v1/robots/{robot.id}/compensate", json={"targets": targets}, headers=op
    ).json()
    assert out["parameter_version_id"] == cand.id
    for answer, q in zip(out["targets"], JOINTS_DEG, strict=True):
        assert answer["reachable"] is True and answer["residual_mm"] < 1e-6
        assert answer["joints_deg"] == pytest.approx(q, abs=1e-6)


def test_a_failed_verdict_is_approved_only_by_an_admins_audited_override(
    client: TestClient, world: World, db: Session
) -> None:
    robot = world.robots["A"]
    activate_example(client, world)
    # below the round-off of the noise-free fit (the walk's session: solved once, module doc)
    robot.warning_level_mm, robot.alarm_level_mm = 1e-13, 2e-13
    db.commit()
    op = world.auth("operator")
    r = _upload(client, world, simulated_document(noise_mm=0.0))
    assert r.status_code == 201, r.text
    solve_once(db, r.json()["id"])
    rec = client.get(f"/api/v1/recalibrations/{r.json()['id']}", headers=op).json()
    verdict = rec["verdict"]
    assert rec["state"] == "awaiting_approval" and not verdict["passed"]
    assert 1e-13 <= verdict["after_max_mm"] < 1e-6 and verdict["warning_mm"] == 1e-13
    assert "held-out point constraints" in rec["next_action"]
    assert "a new point-constraint session" in rec["next_action"]
    refused = client.post(f"/api/v1/recalibrations/{rec['id']}/approve", headers=op)
    assert "not below the warning level" in assert_problem(refused, 409)["detail"]
    login(client, "operator")
    page = client.get(f"/jobs/{rec['id']}")
    assert page.status_code == 200 and 'data-job-action="revalidate"' not in page.text
    assert "held-out point constraints" in page.text
    assert_problem(
        client.post(
            f"/api/v1/recalibrations/{rec['id']}/approve",
            json={"override": True, "reason": "an operator may not override"},
            headers=op,
        ),
        403,
    )
    reason = "seat error of the printed fixture, accepted for the trial"
    r = client.post(
        f"/api/v1/recalibrations/{rec['id']}/approve",
        json={"override": True, "reason": reason},
        headers=world.auth("admin"),
    )
    assert r.status_code == 200, r.text
    assert (r.json()["state"], r.json()["override_reason"]) == ("active", reason)
    db.expire_all()
    assert db.get_one(ParameterVersion, rec["candidate_version_id"]).status == "active"
    audited = db.scalars(
        select(AuditEntry).where(AuditEntry.action == "parameter_version.override")
    ).all()
    assert [(a.entity_id, a.details["reason"]) for a in audited] == [
        (rec["candidate_version_id"], reason)
    ]


def _trim(doc: dict[str, Any], keep: int) -> None:
    doc["constraints"]["placements"][0]["readings"] = doc["constraints"]["placements"][0][
        "readings"
    ][:keep]


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d.update(format="multical.session/1"), "body.format"),
        (lambda d: d["robot"].update(model="ur5"), "body.robot.model"),
        (lambda d: d["constraints"].update(placements=[]), "body.constraints.placements"),
        (lambda d: d["constraints"]["placements"][1]["readings"][2].update(socket=2),
         "body.constraints.placements[1].readings[2].socket"),
        # 2 readings a socket: nothing held out, no folds for the choice of the setting
        (lambda d: _trim(d, 4), "body.constraints.placements"),
        (lambda d: d.pop("constraints"), "body.constraints"),
        # another kind alone goes to its own route; beside: a mixed session, refused
        (lambda d: d.update(tracker=tracker_document()["tracker"]) or d.pop("constraints"),
         "body.tracker"),
        (lambda d: d.update(tracker=tracker_document()["tracker"]), "body.tracker"),
        (lambda d: d.update(measurements=[{"position": 1, "joints_deg": [0.0] * 6,
                                           "displacement_mm": [0.0] * 3}]),
         "body.measurements"),
    ],
)  # fmt: skip
def test_a_bad_constraint_document_is_refused_naming_the_field_and_nothing_is_stored(
    client: TestClient, world: World, db: Session, edit: Any, field: str
) -> None:
    doc = simulated_document(n_per_socket=4)
    edit(doc)
    before = counts(db)
    problem = assert_problem(_upload(client, world, doc), 422, field)
    assert problem["detail"]
    assert counts(db) == before


def test_the_refusals_say_where_each_kind_goes(client: TestClient, world: World) -> None:
    doc = simulated_document(n_per_socket=4)
    _trim(doc, 6)  # socket 0: 3 readings, none held out; socket 1: 3
    for p in doc["constraints"]["placements"][1:]:
        p["readings"] = p["readings"][:6]
    detail = assert_problem(_upload(client, world, doc), 422, "body.constraints.placements")
    assert "no reading is held out" in detail["detail"]
    doc = simulated_document(n_per_socket=4)
    _trim(doc, 4)
    detail = assert_problem(_upload(client, world, doc), 422, "body.constraints.placements")
    assert "fewer than 3 readings after every 4th" in detail["detail"]
    tracker = client.post(
        f"/api/v1/robots/{world.robots['A'].id}/tracker-sessions",
        json=simulated_document(n_per_socket=4),
        headers=world.auth("operator"),
    )
    assert "/constraint-sessions" in assert_problem(tracker, 422, "body.constraints")["detail"]
    body = {"cell_id": world.cells["A"].id, "session": simulated_document(n_per_socket=4)}
    session = client.post("/api/v1/sessions", json=body, headers=world.auth("operator"))
    detail = assert_problem(session, 422, "body.session.constraints")["detail"]
    assert "/constraint-sessions" in detail


def test_another_open_recalibration_is_a_409_and_nothing_is_stored(
    client: TestClient, world: World, db: Session
) -> None:
    activate_example(client, world)
    assert _upload(client, world, simulated_document(n_per_socket=4)).status_code == 201
    before = counts(db)
    r = _upload(client, world, simulated_document(n_per_socket=4))
    assert "of this robot is solving" in assert_problem(r, 409, "path.robot_id")["detail"]
    assert counts(db) == before
    # a viewer may not upload
    assert_problem(_upload(client, world, simulated_document(n_per_socket=4), "viewer"), 403)


def test_the_real_gen3_lite_front_placement_gives_a_candidate_with_a_sensible_verdict(
    client: TestClient, world: World, db: Session
) -> None:
    folder = REALDATA.resolve() / "mukca_gen3lite_franzese2025"
    if not (folder / "data").is_dir():
        pytest.skip(f"the real Gen3 lite data set is not at {folder} (docs/realdata.md)")
    from multical.io.mukca import import_mukca

    doc = import_mukca(folder, "dinova_2", ["front"]).to_dict()
    robot = robot_of_document(db, doc, "dinova_2")
    r = client.post(
        f"/api/v1/robots/{robot.id}/constraint-sessions", json=doc, headers=world.auth("operator")
    )
    assert r.status_code == 201, r.text
    solve_once(db, r.json()["id"])
    rec = client.get(f"/api/v1/recalibrations/{r.json()['id']}", headers=world.auth("viewer"))
    rec = rec.json()
    assert rec["state"] == "awaiting_approval", rec["reason"]
    val, verdict = rec["validation"], rec["verdict"]
    assert (val["n_readings"], val["n_held_out"]) == (43, 14)  # front: 33 + 24 readings
    # on readings it did not see the calibration helps: the nominal Gen3 lite (its ball and
    # placement fitted) is millimetres off its sockets, the candidate about half of that
    assert val["after_mean_mm"] < 0.7 * val["before_mean_mm"]
    assert val["selection"]["chosen"] in SETTINGS
    assert verdict["recorded"]
    assert verdict["passed"] == (val["after_max_mm"] < robot.warning_level_mm)


class _Enough(Exception):
    """Stops the solve after the steps the test looks at."""


def test_the_job_shows_the_cross_validations_steps_while_it_solves(
    client: TestClient, world: World, db: Session
) -> None:
    # the solve's steps reach the API and the job page as the task records them (the task's
    # own callback: tasks.solve_recalibration), one per setting scored on one seed's folds
    op = world.auth("operator")
    activate_example(client, world)
    r = _upload(client, world, simulated_document(noise_mm=0.0))
    assert r.status_code == 201, r.text
    recal_id = r.json()["id"]
    before = client.get(f"/api/v1/recalibrations/{recal_id}", headers=op).json()["progress"]
    assert before["solve_steps_done"] is None and before["solve_steps_total"] is None
    inputs = compute.solve_inputs(db, recal_id)
    assert inputs is not None
    seen = []

    def step(done: int, total: int) -> None:
        repository.record_solve_progress(db, recal_id, done, total)
        db.flush()  # the task's unit of work commits it
        api = client.get(f"/api/v1/recalibrations/{recal_id}", headers=op).json()["progress"]
        seen.append((api["solve_steps_done"], api["solve_steps_total"]))
        if done == 3:
            login(client, "operator")
            page = client.get(f"/jobs/{recal_id}").text
            assert f"3 of {total} cross-validation steps" in page
            assert f'<progress max="{total}" value="3"' in page
            raise _Enough

    with pytest.raises(_Enough):
        compute.solve(inputs, step)
    total = len(SETTINGS) * 5  # 8 settings x 5 fold seeds
    assert seen == [(1, total), (2, total), (3, total)]
