"""An adaptive recalibration in the real service: ``multical serve`` as a
subprocess (its embedded task worker), a virtual cell from ``multical.cell`` as the cell's
gateway, and an operator over the REST API. The service predicts the TCP error after every
batch and stops at the target (the robot's warning level / 5); the identified model then
meets that target on the virtual cell's truth, scored on the prediction's own task volume
(whole-workspace configurations, rigidly registered as the paper's validation); the gate
still validates it before approval, and the job page shows the predicted error falling."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest

from multical.cell import FIXTURE_W_MM, CellConfig, GatewayClient, VirtualCell
from multical.identify.prediction import TaskVolume
from multical.identify.result import load_result
from multical.kinematics.mdh import fk_tcp
from multical.robots import staubli_tx90
from multical.validation import registered_errors
from tests.support.api import ok
from tests.support.recalibration import (
    CellGateway,
    LiveAdmin,
    live_admin,
    operate_until_approval,
    provision,
)

pytestmark = pytest.mark.slow  # a live server and a recalibration: about a minute or more

DEADLINE_S = 600.0  # waits end on a state; this only stops a hung test
PASSWORD = "adaptive-password-1"
BUDGET = 30


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveAdmin]:
    with live_admin(tmp_path_factory.mktemp("adaptive-live"), "ada", PASSWORD) as admin:
        yield admin


def test_an_adaptive_recalibration_stops_at_the_target_and_meets_it_on_the_truth(
    live: LiveAdmin,
) -> None:
    op = live.op
    # 60x: a target takes target_s / 60 = 0.1 s of wall time, the cell's clock for measured_at
    config = CellConfig(seed=7, time_scale=60.0, fixture_W_mm=FIXTURE_W_MM.copy())
    created, token = provision(op, config, "adaptive")
    robot_id = int(created["id"])
    warning = created["warning_level_mm"]
    vc = VirtualCell(config, GatewayClient(live.server.url, token))
    gateway = CellGateway(vc)
    gateway.start()
    try:
        body = {"robot_id": robot_id, "policy": "adaptive", "n_configurations": BUDGET}
        recal = ok(op.post("/api/v1/recalibrations", json=body))
        assert recal["policy"] == "adaptive" and recal["adaptive"]["target_mm"] == warning / 5
        r, seen, _ = operate_until_approval(op, recal["id"], DEADLINE_S)
    finally:
        gateway.halt()
    a = r["adaptive"]
    target = a["target_mm"]
    # it stopped because the prediction reached the target, short of the budget
    assert a["stopped"] and a["target_reached"] is True, a
    assert a["stop_reason"] == "target reached", a
    hist = a["history"]
    assert len(hist) >= 2 and hist[0]["predicted_mean_mm"] > target >= hist[-1]["predicted_mean_mm"]
    n = hist[-1]["n_configurations"]
    assert n == r["progress"]["readings"] == r["progress"]["readings_expected"] < BUDGET
    assert hist[-1]["positions_used"] >= 3
    assert "planning" in seen[1:]  # the service planned again after a batch
    # the device ended at the home position, where the validation check ran
    assert r["position_order"][-1] == 1
    assert r["validation"]["after_max_mm"] is not None
    # the identified model meets the target on the cell's truth over the task volume
    model = load_result(
        ok(op.get(f"/api/v1/parameter-versions/{r['candidate_version_id']}/export"))
    )
    robot = staubli_tx90()
    truth = vc.truth_at(vc.t_s).tcp_mdh
    task = TaskVolume.workspace(robot.joint_limits_rad, config.rod.tcp_mdh(robot.mdh))
    err = registered_errors(fk_tcp(model.tcp_mdh, task.q_rad), fk_tcp(truth, task.q_rad))
    assert err.mean() <= target, (err.mean(), target)
    print(  # the numbers, for docs/planning.md (pytest -s)
        f"adaptive in the service: {n} configurations, positions {r['position_order']}, "
        f"predicted {[round(h['predicted_mean_mm'], 4) for h in hist]} mm, target {target} mm, "
        f"realised mean {err.mean():.4f} mm, validation max {r['validation']['after_max_mm']:.4f}"
        f" mm, estimated cell time {r['estimated_cell_time_min']:.1f} min"
    )
    # the job page shows the predicted error falling, in mm, with the target
    with httpx.Client(base_url=live.server.url, timeout=60) as page:
        ok(page.post("/api/v1/auth/login", json={"username": "ada", "password": PASSWORD}))
        html = page.get(f"/jobs/{r['id']}").text
    assert 'id="job-adaptive"' in html and f"{target:.4f} mm" in html
    for h in hist:
        assert f"{h['predicted_mean_mm']:.4f} mm" in html, h
    assert ("the device pose is still open" in html) == (hist[0]["positions_used"] < 3)
    assert "reached the target" in html
    # the time model learned the cell's real cycle from this job's first batches' readings
    learned = r["learned_time"]
    assert learned is not None and learned["intervals"] >= 1, learned
    assert config.target_s / config.time_scale <= learned["per_configuration_s"] < 30.0
    assert learned["estimated_cell_time_min"] < r["estimated_cell_time_min"]
    # the gate still judges it: approval goes through the gate (passes here)
    assert r["verdict"]["passed"] is True, r["verdict"]
    done = ok(op.post(f"/api/v1/recalibrations/{r['id']}/approve"))
    assert done["state"] == "active", done
