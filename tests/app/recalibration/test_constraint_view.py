"""A stored point-constraint session as the 3D view draws it (``app.viewer.constraint_points``
through ``app.viewer.data.load``), on both databases: uploaded over the REST API and
identified by the solve task's own functions as in test_constraint_gate.py. Before the
candidate exists the nominal model's prediction is drawn (the ball and the placements fitted
to the kept readings, said so); with it, each reading's predicted ball centre and its fitted
socket in the base frame come from the version's constraints result, and the held-out
residuals are the recalibration's validation numbers, on the same colour scale."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import viser
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from app.models import ParameterVersion
from app.recalibration.constraints import split
from app.viewer import data, draw, tracker_draw
from multical.identify.constraints import calibrate_constraints
from multical.measurement.constraints import parse_constraints
from multical.robots.presets import preset
from tests.support.constraints import simulated_document
from tests.support.uploaded import activate_example, solve_once
from tests.support.world import World


@pytest.fixture(scope="module")
def server() -> Iterator[viser.ViserServer]:
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def test_a_constraint_session_in_the_view_has_the_balls_the_sockets_and_the_gates_numbers(
    client: TestClient, world: World, db: Session, server: viser.ViserServer
) -> None:
    robot = world.robots["A"]
    activate_example(client, world)
    doc = simulated_document(noise_mm=0.0)
    r = client.post(
        f"/api/v1/robots/{robot.id}/constraint-sessions", json=doc, headers=world.auth("operator")
    )
    assert r.status_code == 201, r.text
    recal_id, session_id = r.json()["id"], r.json()["session_id"]
    session = parse_constraints(doc, preset("staubli_tx90"))
    kept, out = split(session)

    # still solving: the nominal model, the ball and the placements fitted to the kept ones
    scene = data.load(db, robot.id, session_id)
    t = scene.tracker
    assert t is not None and scene.tracker_problem is None and t.kind == "constraints"
    assert t.version_id is None and "nominal model" in t.model
    assert np.flatnonzero(t.held_out).tolist() == out
    nominal = calibrate_constraints(session.subset(kept), parameters=[])
    np.testing.assert_allclose(
        t.predicted_base_mm, nominal.predict_base_mm(session.joints_rad), atol=1e-6
    )
    assert t.sockets_base_mm.shape == (6, 3)  # 3 placements x 2 sockets
    server.scene.reset()
    reg = draw.Registry()
    tracker_draw.tracker(server.scene, reg, scene, 100.0)
    draw.legend(server.scene, reg, scene)
    nodes = reg.nodes
    assert nodes["/tracker/calibration"]["points"] == len(kept) == 36
    assert nodes["/tracker/held_out"]["points"] == len(out) == 12
    assert nodes["/tracker/sockets"]["points"] == 6
    assert nodes["/tracker/label"]["text"].startswith(
        f"point-constraint session {session_id}, nominal model"
    )
    assert nodes["/legend/title"]["text"] == "TCP error and constraint residual, mm"

    solve_once(db, recal_id)
    rec = client.get(f"/api/v1/recalibrations/{recal_id}", headers=world.auth("viewer")).json()
    assert rec["state"] == "awaiting_approval", rec["reason"]
    val = rec["validation"]
    cand = db.get_one(ParameterVersion, rec["candidate_version_id"])
    db.expire_all()
    scene = data.load(db, robot.id, session_id)
    t = scene.tracker
    assert t is not None and (t.version_id, t.version) == (cand.id, cand.version)
    assert t.model == f"candidate v{cand.version} (made from this session)"
    # the held-out ones are the validation's: the same readings, the same numbers
    np.testing.assert_allclose(t.residual_mm[t.held_out], val["errors_after_mm"], atol=2e-6)
    assert t.held_out_mean_mm == pytest.approx(val["after_mean_mm"], abs=1e-9)
    assert t.held_out_max_mm == pytest.approx(val["after_max_mm"], abs=1e-9)
    assert t.calibration_max_mm == pytest.approx(val["residual_max_mm"], abs=1e-9)
    assert t.max_mm is not None and scene.scale.max_mm >= t.max_mm
