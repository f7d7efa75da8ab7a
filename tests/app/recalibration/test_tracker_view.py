"""A stored tracker session as the 3D view draws it (``app.viewer.tracker_points`` through
``app.viewer.data.load``), held to the library directly, on both databases: uploaded over
the REST API and identified by the solve task's own functions as in test_tracker_gate.py.
Before the candidate exists the nominal model's prediction is drawn (the frame and target
fitted to the calibration points, said so); with it, the points are the instrument-frame
points mapped by the version's identified instrument frame, the residuals the version's
tracker result's own, the held-out ones the recalibration's validation numbers."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import viser
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from app.models import MeasurementSession, ParameterVersion
from app.recalibration import compute
from app.viewer import data, draw, tracker_draw
from multical.identify.tracker import calibrate_tracker, tracker_predictor
from multical.kinematics.transforms import apply_T
from multical.measurement.tracker import parse_tracker
from multical.robots.presets import preset
from tests.support import verdicts
from tests.support.tracker import N_POINTS, simulated_document
from tests.support.world import World


@pytest.fixture(scope="module")
def server() -> Iterator[viser.ViserServer]:
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def _upload(client: TestClient, world: World) -> dict[str, int]:
    """The example version active (the device frame known), then the simulated session."""
    robot, admin = world.robots["A"], world.auth("admin")
    _, result = verdicts.load_example()
    v = client.post(
        f"/api/v1/robots/{robot.id}/parameter-versions", json={"result": result}, headers=admin
    )
    assert v.status_code == 201, v.text
    r = client.post(f"/api/v1/parameter-versions/{v.json()['id']}/activate", headers=admin)
    assert r.status_code == 200, r.text
    r = client.post(
        f"/api/v1/robots/{robot.id}/tracker-sessions",
        json=simulated_document(),
        headers=world.auth("operator"),
    )
    assert r.status_code == 201, r.text
    return {"recal": r.json()["id"], "session": r.json()["session_id"], "robot": robot.id}


def test_a_tracker_session_in_the_view_has_the_librarys_points_and_the_gates_numbers(
    client: TestClient, world: World, db: Session, server: viser.ViserServer
) -> None:
    ids = _upload(client, world)
    doc = simulated_document()
    session = parse_tracker(doc, preset("staubli_tx90"))
    m_I, q = session.points_I_mm, session.joints_rad
    held = np.arange(N_POINTS) % 4 == 3

    # still solving: the nominal model, its frame and target fitted to the calibration points
    scene = data.load(db, ids["robot"], ids["session"])
    t = scene.tracker
    assert t is not None and scene.tracker_problem is None
    assert t.version_id is None and "nominal model" in t.model
    assert t.held_out.tolist() == held.tolist()
    nominal = calibrate_tracker(session.subset(np.flatnonzero(~held)), parameters=[])
    expected = np.linalg.norm(nominal.predict_I_mm(q) - m_I, axis=1)
    np.testing.assert_allclose(t.residual_mm, expected, atol=1e-6)
    np.testing.assert_allclose(t.measured_base_mm, apply_T(nominal.T_base_I, m_I), atol=1e-6)
    mean = t.held_out_mean_mm
    assert mean is not None and mean > 1.0  # the simulated errors are far above the noise
    # drawn on a real scene: the split's counts, the label saying which model
    server.scene.reset()
    reg = draw.Registry()
    tracker_draw.tracker(server.scene, reg, scene, 100.0)
    draw.legend(server.scene, reg, scene)
    nodes = reg.nodes
    assert nodes["/tracker/calibration"]["points"] == int((~held).sum()) == 45
    assert nodes["/tracker/held_out"]["points"] == int(held.sum()) == 15
    assert nodes["/tracker/residuals"]["points"] == N_POINTS
    assert nodes["/tracker/label"]["text"] == (
        f"tracker session {ids['session']}, nominal model (no version from this session yet): "
        f"residual, mm, held out mean {mean:.3f}, max {t.held_out_max_mm:.3f}"
    )
    assert nodes["/legend/title"]["text"] == "TCP error and tracker residual, mm"

    inputs = compute.solve_inputs(db, ids["recal"])
    assert inputs is not None
    compute.store_solution(db, inputs, compute.solve(inputs))
    rec = client.get(f"/api/v1/recalibrations/{ids['recal']}", headers=world.auth("viewer"))
    rec = rec.json()
    assert rec["state"] == "awaiting_approval", rec["reason"]
    val = rec["validation"]
    cand = db.get_one(ParameterVersion, rec["candidate_version_id"])

    db.expire_all()
    scene = data.load(db, ids["robot"], ids["session"])
    t = scene.tracker
    assert t is not None
    assert (t.version_id, t.version) == (cand.id, cand.version)
    assert t.model == f"candidate v{cand.version} (made from this session)"
    tres = cand.result["tracker_result"]
    T_base_I = np.asarray(tres["T_base_I"], dtype=float)
    predicted_I = tracker_predictor(tres)(q)
    np.testing.assert_allclose(t.measured_base_mm, apply_T(T_base_I, m_I), atol=1e-9)
    np.testing.assert_allclose(t.predicted_base_mm, apply_T(T_base_I, predicted_I), atol=1e-9)
    np.testing.assert_allclose(t.residual_mm, np.linalg.norm(m_I - predicted_I, axis=1), atol=1e-9)
    # the held-out ones are the validation's: the same readings, the same numbers
    assert np.flatnonzero(t.held_out).tolist() == val["held_out_readings"]
    np.testing.assert_allclose(t.residual_mm[t.held_out], val["errors_after_mm"], atol=2e-6)
    assert t.held_out_mean_mm == pytest.approx(val["after_mean_mm"], abs=1e-9)
    assert t.held_out_max_mm == pytest.approx(val["after_max_mm"], abs=1e-9)
    assert t.calibration_max_mm == pytest.approx(val["residual_max_mm"], abs=1e-9)
    assert (t.n_calibration, t.n_held_out) == (val["n_readings"], val["n_held_out"])
    # the colour scale covers the residuals drawn
    assert t.max_mm is not None and scene.scale.max_mm >= t.max_mm


def test_a_device_session_has_no_tracker_points(
    client: TestClient, world: World, db: Session
) -> None:
    ms = MeasurementSession(
        cell_id=world.robots["A"].cell_id, robot_id=world.robots["A"].id, kind="calibration",
        setup={}, note="",
    )  # fmt: skip
    db.add(ms)
    db.flush()
    scene = data.load(db, world.robots["A"].id, ms.id)
    assert scene.tracker is None and scene.tracker_problem is None
