"""The PLC side of a recalibration and of the hand-out, against a real ``multical serve``
(SQLite), the PLC simulator (a real asyncua server) and the bridge (``multical gateway opcua``,
Sign & Encrypt):

- a five-position recalibration whose mounts are all asked for on the PLC's ``Mount`` nodes
  and confirmed by the PLC (its sensor), never asked for while the robot is busy; no
  operator confirms a mount over REST;
- the home joints and the parameter version published on the PLC, rewritten after a PLC
  restart and after the recalibration's version is activated;
- a job handed out just as the PLC switched to producing: no target is taken up while the
  robot produces.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from multical.cell import FIXTURE_W_MM, CellConfig
from multical.kinematics.transforms import apply_T
from multical.robots import Rod, staubli_tx90
from multical.simulate.session import default_T_base_W, reach_datum
from tests.support.api import ok
from tests.support.opcua import Rig, readings
from tests.support.waits import wait_until

pytestmark = pytest.mark.slow  # each runs the bridge against a live `multical serve`

CELL = CellConfig(seed=5, time_scale=50.0, production_s=0.0, target_s=1.0)


@pytest.fixture(scope="module")
def live(admin_service: dict[str, Any]) -> dict[str, Any]:
    return admin_service


def _targets_deg(k: int) -> list[list[float]]:
    """k poses of the robot with the ball in the device at position 1."""
    robot, rod = staubli_tx90(), Rod(125.0, 500.0, 90.0)
    datum = apply_T(default_T_base_W(), FIXTURE_W_MM[0])
    q = reach_datum(robot, rod.tcp_mdh(robot.mdh), datum, k, np.random.default_rng(0))
    return np.round(np.rad2deg(q), 6).tolist()


def _cell(live: dict[str, Any], name: str) -> dict[str, Any]:
    """A cell as commissioning makes it (no schedule: nothing but what the test asks runs)."""
    op = live["op"]
    cell = ok(op.post("/api/v1/cells", json={"name": name}))
    robot = ok(op.post("/api/v1/robots", json={"cell_id": cell["id"], "name": f"{name}-r"}))
    rod = CELL.rod
    ok(op.post("/api/v1/rods", json={"cell_id": cell["id"], "l1_mm": rod.l1_mm,
                                      "l2_mm": rod.l2_mm, "gamma_deg": rod.gamma_deg}))  # fmt: skip
    T = np.asarray(CELL.T_base_W)  # the base pose as an installer measures it
    ok(op.post("/api/v1/fixtures", json={
        "cell_id": cell["id"], "positions_mm": np.asarray(CELL.fixture_W_mm).tolist(),
        "home_position": 1, "base_origin_mm": T[:3, 3].tolist(),
        "base_yaw_deg": float(np.rad2deg(np.arctan2(T[1, 0], T[0, 0]))),
    }))  # fmt: skip
    token = ok(op.post(f"/api/v1/cells/{cell['id']}/gateway-tokens", json={"name": "gw"}))
    return {"cell": cell, "robot": robot, "token": token["token"]}


def _gateway(live: dict[str, Any], token: str) -> httpx.Client:
    return httpx.Client(
        base_url=live["server"].url, headers={"Authorization": f"Bearer {token}"}, timeout=30
    )


def _recal(op: httpx.Client, recal_id: int) -> dict[str, Any]:
    return dict(ok(op.get(f"/api/v1/recalibrations/{recal_id}")))


def test_a_recalibration_mounted_from_the_plc_never_asked_while_the_robot_is_busy(
    live: dict[str, Any], rigs: list[Rig], tmp_path: Path
) -> None:
    op: httpx.Client = live["op"]
    c = _cell(live, "mount-plc")
    rig = Rig(tmp_path / "rig", CELL, live["server"].url, c["token"], batch_size=10,
              simulator={"auto_mount": True})  # fmt: skip  # a sensor sees the device
    rigs.append(rig)
    plc = rig.plc
    gw = _gateway(live, c["token"])
    # the robot is busy (a production cycle the PLC finishes) when the mount is asked for
    plc.force_state = "producing"
    rig.start_bridge()
    # the home joints and the version (none active: the nominal model, 0) are on the PLC
    first = ok(gw.get("/api/v1/gateway/cell"))["robot"]
    assert first["parameter_version"] == 0 and len(first["home_joints_deg"]) == 6
    wait_until(
        lambda: plc.read("home_joints_deg") == pytest.approx(first["home_joints_deg"]),
        "home joints published",
        alive=rig.bridge_dead,
    )
    recal = ok(op.post("/api/v1/recalibrations", json={"robot_id": c["robot"]["id"]}))
    rid = recal["id"]
    waiting = wait_until(
        lambda: (r := _recal(op, rid))["state"] == "awaiting_mount" and r["mount_waiting"],
        "the first mount awaited",
        alive=rig.bridge_dead,
    )
    assert "robot reports busy" in waiting or "stop flag" in waiting, waiting
    # the service says why it waits; the bridge heartbeats busy, and asks the PLC nothing
    wait_until(lambda: plc.read("stop_flag") is True, "the stop flag on the PLC")
    beats = ok(op.get(f"/api/v1/cells/{c['cell']['id']}"))["last_heartbeat_at"]
    wait_until(
        lambda: ok(op.get(f"/api/v1/cells/{c['cell']['id']}"))["last_heartbeat_at"] != beats,
        "a heartbeat with the stop flag set",
        alive=rig.bridge_dead,
    )
    assert ok(gw.get("/api/v1/gateway/cell"))["mount"]["ready"] is False
    assert plc.mount_prompts == [] and plc.read("mount_request") is False

    # the production cycle ends: the cell is stopped for the mount, the PLC is asked for each
    plc.force_state = None
    end = wait_until(
        lambda: (r := _recal(op, rid))["state"] in ("awaiting_approval", "failed") and r,
        "measured through its positions",
        alive=rig.bridge_dead,
    )
    assert end["state"] == "awaiting_approval", end
    order = end["position_order"]
    assert sorted(order) == [1, 2, 3, 4, 5]
    # every mount asked on the PLC with the robot idle, confirmed by it, in the plan's order
    assert [p.what for p in plc.mount_prompts] == order
    assert all(p.robot_state == "idle" and p.recalibration_id == rid for p in plc.mount_prompts)
    assert [(m.sequence, m.what) for m in plc.mounts] == [
        (p.sequence, p.what) for p in plc.mount_prompts
    ]
    assert len({p.sequence for p in plc.mount_prompts}) == 5  # a new sequence for each
    log = rig.log.read_text()
    assert log.count("mount: the PLC confirmed the device at position") == 5, log
    # every reading of the recalibration was taken at the position the PLC mounted then
    mounted_at = {m.sequence: m.what for m in plc.mounts}
    assert set(mounted_at.values()) == {1, 2, 3, 4, 5}
    stored = readings(op, end["session_id"])
    assert stored and {r["target_id"] for r in stored} <= {x.target_id for x in plc.latched}
    assert plc.read("mount_request") is False

    # the PLC restarts: the home joints and the version are written again
    rig.thread.stop()
    rig.thread.start()
    wait_until(
        lambda: plc.read("home_joints_deg") == pytest.approx(first["home_joints_deg"]),
        "home joints rewritten after the PLC restart",
        alive=rig.bridge_dead,
    )
    # approval activates the new version: the PLC gets its number and its home
    ok(op.post(f"/api/v1/recalibrations/{rid}/approve", json={}))
    robot = ok(gw.get("/api/v1/gateway/cell"))["robot"]
    assert robot["parameter_version"] >= 1
    wait_until(
        lambda: plc.read("parameter_version") == robot["parameter_version"],
        "the activated version on the PLC",
        alive=rig.bridge_dead,
    )
    assert plc.read("home_joints_deg") == pytest.approx(robot["home_joints_deg"])
    gw.close()


def test_a_mount_confirmation_is_refused_while_the_cell_is_not_stopped(
    live: dict[str, Any],
) -> None:
    """The gateway's confirmation goes through the operator's interlock."""
    op: httpx.Client = live["op"]
    c = _cell(live, "mount-refused")
    gw = _gateway(live, c["token"])
    rid = ok(op.post("/api/v1/recalibrations", json={"robot_id": c["robot"]["id"]}))["id"]
    r = wait_until(lambda: (x := _recal(op, rid))["state"] == "awaiting_mount" and x, "planned")
    prompt = ok(gw.get("/api/v1/gateway/cell"))["mount"]
    assert prompt["recalibration_id"] == rid and prompt["position"] == r["current_position"]
    assert prompt["ready"] is False and "no heartbeat" in prompt["waiting"]
    body = {"recalibration_id": rid, "position": r["current_position"]}
    refused = gw.post("/api/v1/gateway/mount", json=body)
    assert refused.status_code == 409, refused.text
    assert "not stopped for the mount" in refused.json()["detail"]
    assert _recal(op, rid)["state"] == "awaiting_mount"
    # another cell's token does not reach this recalibration
    other = _cell(live, "mount-other")
    with _gateway(live, other["token"]) as gw2:
        assert gw2.post("/api/v1/gateway/mount", json=body).status_code == 404
    gw.close()


@pytest.mark.parametrize("broken", [None, "accepts_while_producing"])
def test_a_job_handed_out_as_the_plc_goes_producing_waits_for_the_intermission(
    live: dict[str, Any], rigs: list[Rig], tmp_path: Path, broken: str | None
) -> None:
    """The bridge offers a job's first target; before the PLC's next scan the robot has
    started producing. Our PLC program does not take it up while producing; the bridge
    withdraws the offer and offers it again at the intermission. (The program that takes
    requests up while producing, run the same way, is caught by the same assertion.)"""
    op: httpx.Client = live["op"]
    c = _cell(live, f"race-prod-{broken or 'ok'}")
    sim: dict[str, Any] = {"broken": frozenset({broken})} if broken else {}
    rig = Rig(tmp_path / "rig", CELL, live["server"].url, c["token"], simulator=sim)
    rigs.append(rig)
    plc = rig.plc
    rig.start_bridge()
    cell_url = f"/api/v1/cells/{c['cell']['id']}"
    wait_until(lambda: ok(op.get(cell_url))["robot_state"] == "idle", "the bridge reports idle",
               alive=rig.bridge_dead)  # fmt: skip
    plc.paused = True  # the PLC's scan holds: what it publishes stays 'idle'
    job = ok(op.post("/api/v1/jobs", json={
        "cell_id": c["cell"]["id"], "kind": "check",
        "targets": [{"joints_deg": q} for q in _targets_deg(3)],
    }))  # fmt: skip
    wait_until(
        lambda: plc.read("request") is True, "the first target offered", alive=rig.bridge_dead
    )
    offered = plc.read("sequence")
    plc.force_state = "producing"  # the production cycle began before JobActive reached it
    plc.paused = False
    if broken is None:
        wait_until(
            lambda: "went producing before it took request" in rig.log.read_text(),
            "the offer withdrawn",
            alive=rig.bridge_dead,
        )
        wait_until(lambda: plc.read("request") is False, "Request false", alive=rig.bridge_dead)
    else:
        wait_until(lambda: plc.taken, "the request taken up", alive=rig.bridge_dead)
    plc.force_state = None  # the cycle ends; JobActive holds the intermission
    wait_until(
        lambda: ok(op.get(f"/api/v1/jobs/{job['id']}"))["state"] == "completed",
        "job done",
        alive=rig.bridge_dead,
    )
    producing = [t for t in plc.taken if t.robot_state != "idle"]
    if broken is None:
        assert producing == [], producing  # no target taken up while the robot produced
        assert plc.taken[0].sequence > offered  # offered again, with a new sequence
    else:
        assert producing and producing[0].sequence == offered
