"""A tracker session through the service's gate (app/recalibration/tracker.py), on both
databases: uploaded for a robot over the REST API, identified by the solve task's own
functions, its candidate judged on the held-out readings (every 4th) and recorded with the
levels, approved by the operator, and active. A bad document is refused with the field
named and nothing stored; the real UR5 laser-tracker data set gives a candidate with a
sensible verdict.

The simulated truth: the cell's TX90 with MDH errors on links 1-5, a target off the flange
axis, the instrument frame somewhere in the cell, 0.01 mm of tracker noise.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import CheckSet, ParameterVersion
from app.recalibration import compute
from tests.support.api import assert_problem, login
from tests.support.tracker import N_POINTS, NOISE_MM, simulated_document
from tests.support.uploaded import (
    activate_example,
    assert_recorded_verdict,
    assert_residual_rows,
    counts,
    robot_of_document,
)
from tests.support.world import World

REALDATA = Path(__file__).resolve().parents[3] / ".." / "shared" / "realdata"


def _solve(db: Session, recal_id: int) -> None:
    """The solve task's body (app/recalibration/tasks.py) on the test's connection."""
    inputs = compute.solve_inputs(db, recal_id)
    assert inputs is not None
    compute.store_solution(db, inputs, compute.solve(inputs))


def test_a_tracker_session_goes_upload_candidate_gate_approval_active(
    client: TestClient, world: World, db: Session
) -> None:
    robot = world.robots["A"]
    op = world.auth("operator")
    v1 = activate_example(client, world)
    r = client.post(
        f"/api/v1/robots/{robot.id}/tracker-sessions",
        json=simulated_document(),
        params={"note": "tracker, simulated"},
        headers=op,
    )
    assert r.status_code == 201, r.text
    up = r.json()
    assert (up["state"], up["source"], up["previous_version_id"]) == (
        "solving",
        "tracker",
        v1["id"],
    )
    ms = client.get(f"/api/v1/sessions/{up['session_id']}", headers=op).json()
    assert (ms["n_points"], ms["n_readings"], ms["robot_id"]) == (N_POINTS, 0, robot.id)
    exported = client.get(f"/api/v1/sessions/{up['session_id']}/export", headers=op).json()
    assert exported["format"] == "multical.session/2"
    assert len(exported["tracker"]["points"]) == N_POINTS

    _solve(db, up["id"])
    rec = client.get(f"/api/v1/recalibrations/{up['id']}", headers=op).json()
    assert rec["state"] == "awaiting_approval", rec["reason"]
    val, verdict = rec["validation"], rec["verdict"]
    # the split: every 4th reading held out (3, 7, ..., 59), 45 identify
    assert val["held_out_readings"] == list(range(3, N_POINTS, 4))
    assert (val["n_readings"], val["n_held_out"]) == (45, 15)
    assert len(val["errors_after_mm"]) == len(val["errors_before_mm"]) == 15
    # the truth is recovered to the noise on readings it did not see; the example version
    # (another robot's calibration) is far off them
    assert val["after_max_mm"] < 6 * NOISE_MM
    assert val["before_mean_mm"] > 10 * val["after_mean_mm"]
    assert val["residual_max_mm"] < 6 * NOISE_MM
    # the verdict: recorded, with the levels and the numbers it rests on
    assert_recorded_verdict(verdict, val, robot)
    assert f"{val['after_max_mm']:.3f} mm" in verdict["summary"]
    cand = db.get_one(ParameterVersion, rec["candidate_version_id"])
    assert cand.status == "candidate" and cand.session_id == up["session_id"]
    assert cand.result["format"] == "multical.result/1"
    assert cand.result["tracker_result"]["format"] == "multical.tracker-result/1"
    assert cand.result["T_base_W"] == db.get_one(ParameterVersion, v1["id"]).result["T_base_W"]
    # a tracker candidate is judged on its held-out readings, not measured again at home
    assert_problem(
        client.post(f"/api/v1/recalibrations/{up['id']}/revalidate", headers=op), 409, "path"
    )

    # the session page: its points, residuals and verdict, and the way to the approval
    login(client, "operator")
    page = client.get(f"/sessions/{up['session_id']}")
    assert page.status_code == 200, page.text
    assert f'<span id="tracker-points">{N_POINTS} points</span>' in page.text
    assert_residual_rows(page.text, "tracker", val)
    assert "PASSED (validation)" in page.text and f'href="/jobs/{up["id"]}"' in page.text
    job = client.get(f"/jobs/{up['id']}")
    assert job.status_code == 200 and 'data-job-action="approve"' in job.text
    assert "from an uploaded tracker session" in job.text and "positions done" not in job.text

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


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d["tracker"]["points"][3].pop("position_mm"),
         "body.tracker.points[3].position_mm"),
        (lambda d: d["tracker"]["points"][5]["joints_deg"].pop(),
         "body.tracker.points[5].joints_deg"),
        (lambda d: d.update(format="multical.session/1"), "body.format"),
        (lambda d: d.pop("tracker"), "body.tracker"),
        (lambda d: d.update(constraints=d.pop("tracker")), "body.constraints"),
        # device readings beside the points: a mixed session, not dropped silently
        (lambda d: d.update(measurements=[{"position": 1, "joints_deg": [0.0] * 6,
                                           "displacement_mm": [0.0] * 3}]),
         "body.measurements"),
        (lambda d: d["robot"].update(model="ur5"), "body.robot.model"),
        (lambda d: d["tracker"].update(points=d["tracker"]["points"][:13]), "body.tracker.points"),
    ],
)  # fmt: skip
def test_a_bad_tracker_document_is_refused_naming_the_field_and_nothing_is_stored(
    client: TestClient, world: World, db: Session, edit: Any, field: str
) -> None:
    doc = simulated_document()
    edit(doc)
    before = counts(db)
    r = client.post(
        f"/api/v1/robots/{world.robots['A'].id}/tracker-sessions",
        json=doc,
        headers=world.auth("operator"),
    )
    problem = assert_problem(r, 422, field)
    assert problem["detail"]
    assert counts(db) == before


def test_too_few_points_after_the_split_says_so(client: TestClient, world: World) -> None:
    doc = simulated_document()
    doc["tracker"]["points"] = doc["tracker"]["points"][:13]  # 10 kept: 11 are needed
    r = client.post(
        f"/api/v1/robots/{world.robots['A'].id}/tracker-sessions",
        json=doc,
        headers=world.auth("operator"),
    )
    assert "every 4th point is held out" in assert_problem(r, 422, "body.tracker.points")["detail"]


def test_the_real_ur5_tracker_session_gives_a_candidate_with_a_sensible_verdict(
    client: TestClient, world: World, db: Session
) -> None:
    folder = REALDATA.resolve() / "pauljac_ur5_jacobi2025"
    if not (folder / "data").is_dir():
        pytest.skip(f"the real UR5 data set is not at {folder} (docs/realdata.md)")
    from multical.io.realdata import pauljac_ur5_jacobi2025

    doc = pauljac_ur5_jacobi2025(folder, "grid").to_dict()
    robot = robot_of_document(db, doc, "ur5")
    r = client.post(
        f"/api/v1/robots/{robot.id}/tracker-sessions", json=doc, headers=world.auth("operator")
    )
    assert r.status_code == 201, r.text
    _solve(db, r.json()["id"])
    rec = client.get(f"/api/v1/recalibrations/{r.json()['id']}", headers=world.auth("viewer"))
    rec = rec.json()
    assert rec["state"] == "awaiting_approval", rec["reason"]
    val, verdict = rec["validation"], rec["verdict"]
    assert (val["n_readings"], val["n_held_out"]) == (750, 250)
    # the calibration helps on points it did not see: the nominal UR5 (its frame and target
    # fitted) is about 0.7 mm off the points, the candidate about 0.1 mm (docs/realdata.md)
    assert val["after_mean_mm"] < 0.2 < 0.4 < val["before_mean_mm"]
    assert verdict["recorded"]
    assert verdict["passed"] == (val["after_max_mm"] < robot.warning_level_mm)
    assert verdict["warning_mm"] == robot.warning_level_mm


def test_a_candidate_over_the_warning_level_on_its_held_out_points_is_not_approved(
    client: TestClient, world: World, db: Session
) -> None:
    robot = world.robots["A"]
    activate_example(client, world)
    robot.warning_level_mm, robot.alarm_level_mm = 0.005, 0.01  # below the tracker's noise
    db.commit()
    op = world.auth("operator")
    r = client.post(
        f"/api/v1/robots/{robot.id}/tracker-sessions", json=simulated_document(), headers=op
    )
    assert r.status_code == 201, r.text
    _solve(db, r.json()["id"])
    rec = client.get(f"/api/v1/recalibrations/{r.json()['id']}", headers=op).json()
    verdict = rec["verdict"]
    assert rec["state"] == "awaiting_approval" and not verdict["passed"]
    assert verdict["warning_mm"] == 0.005 and verdict["after_max_mm"] >= 0.005
    assert "held-out tracker points" in rec["next_action"]
    refused = client.post(f"/api/v1/recalibrations/{rec['id']}/approve", headers=op)
    assert "not below the warning level 0.005 mm" in assert_problem(refused, 409)["detail"]
    # the page offers what can be done: no "Validate again" (the held-out points are the
    # session's own: judging again is uploading again), the refusal says so
    login(client, "operator")
    page = client.get(f"/jobs/{rec['id']}")
    assert page.status_code == 200 and 'data-job-action="revalidate"' not in page.text
    assert "held-out tracker points" in page.text and "validate again" not in page.text.lower()
    db.expire_all()
    assert db.get_one(ParameterVersion, rec["candidate_version_id"]).status == "candidate"
