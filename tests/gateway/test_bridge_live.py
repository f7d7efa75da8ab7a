"""The OPC UA bridge against a real ``multical serve`` (SQLite) and the PLC simulator (a real
asyncua server), Basic256Sha256 Sign & Encrypt with a client certificate and a password:
a check job end to end, the stop flag reaching the PLC, and the faults of issue 19 with
every target ending with exactly one reading."""

from __future__ import annotations

import datetime as dt
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from appdbs import new_database
from liveserver import LiveServer, multical
from opcuahelp import Rig, readings, wait_until

from multical.cell import FIXTURE_W_MM, CellConfig
from multical.kinematics.transforms import apply_T
from multical.robots import Rod, staubli_tx90
from multical.simulate.session import default_T_base_W, reach_datum

PLC_CELL = {"time_scale": 50.0, "production_s": 0.0, "target_s": 1.0}


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    folder = tmp_path_factory.mktemp("opcua-live")
    url = new_database("sqlite", folder)
    holder: dict[str, Any] = {"server": LiveServer(url, folder), "url": url, "folder": folder}
    try:
        env = holder["server"].env
        multical(
            env,
            "admin",
            "create-user",
            "boss",
            "--role",
            "admin",
            "--password-stdin",
            stdin="correct horse battery\n",
        )
        admin = multical(env, "admin", "create-token", "--user", "boss")
        auth = {"Authorization": f"Bearer {admin}"}
        holder["op"] = httpx.Client(base_url=holder["server"].url, headers=auth, timeout=30)
        yield holder
        holder["op"].close()
    finally:
        holder["server"].stop()


def _new_cell(live: dict[str, Any], name: str) -> dict[str, Any]:
    env, op = live["server"].env, live["op"]
    multical(env, "admin", "create-cell", name)
    cid = next(c["id"] for c in op.get("/api/v1/cells").json()["items"] if c["name"] == name)
    assert op.post("/api/v1/robots", json={"cell_id": cid, "name": f"{name}-tx90"}).is_success
    rod = {"cell_id": cid, "l1_mm": 125, "l2_mm": 500, "gamma_deg": 90}
    assert op.post("/api/v1/rods", json=rod).is_success
    fixture = {"cell_id": cid, "positions_mm": FIXTURE_W_MM.tolist(), "home_position": 1}
    assert op.post("/api/v1/fixtures", json=fixture).is_success
    return {"cell_id": cid, "token": multical(env, "admin", "create-token", "--cell", name)}


def _targets_deg(k: int, seed: int = 0) -> list[list[float]]:
    robot, rod = staubli_tx90(), Rod(125.0, 500.0, 90.0)
    datum = apply_T(default_T_base_W(), FIXTURE_W_MM[0])
    q = reach_datum(robot, rod.tcp_mdh(robot.mdh), datum, k, np.random.default_rng(seed))
    return np.round(np.rad2deg(q), 6).tolist()


def _job(op: httpx.Client, cell_id: int, k: int, seed: int = 0) -> dict[str, Any]:
    body = {
        "cell_id": cell_id,
        "kind": "check",
        "targets": [{"joints_deg": q} for q in _targets_deg(k, seed)],
    }
    r = op.post("/api/v1/jobs", json=body)
    assert r.status_code == 201, r.text
    return dict(r.json())


@pytest.fixture
def rig_factory(live: dict[str, Any], tmp_path: Path) -> Iterator[Any]:
    rigs: list[Rig] = []

    def make(name: str, **kw: Any) -> tuple[Rig, dict[str, Any]]:
        cell = _new_cell(live, name)
        config = CellConfig(seed=len(rigs) + 3, **{**PLC_CELL, **kw.pop("cell", {})})
        rig = Rig(tmp_path / name, config, live["server"].url, cell["token"], **kw)
        rigs.append(rig)
        return rig, cell

    yield make
    for r in rigs:
        r.close()


def _state(op: httpx.Client, job_id: int) -> dict[str, Any]:
    return dict(op.get(f"/api/v1/jobs/{job_id}").json())


def _exactly_once(op: httpx.Client, job: dict[str, Any]) -> list[dict[str, Any]]:
    detail = _state(op, job["id"])
    stored = readings(op, job["session_id"])
    counts = Counter(r["target_id"] for r in stored)
    assert counts == Counter({t["id"]: 1 for t in detail["targets"]})  # none lost, none twice
    return stored


def test_a_check_job_through_opcua_sign_and_encrypt(live: dict[str, Any], rig_factory: Any) -> None:
    rig, cell = rig_factory("opc1")
    op: httpx.Client = live["op"]
    job = _job(op, cell["cell_id"], 6)
    rig.start_bridge()
    wait_until(lambda: _state(op, job["id"])["state"] == "completed", "job done", rig.bridge_dead)
    stored = _exactly_once(op, job)
    latched = {x.target_id: x for x in rig.plc.latched}
    for r in stored:  # what the server holds is what the PLC latched, its timestamp included
        x = latched[r["target_id"]]
        assert r["displacement_mm"] == pytest.approx(x.displacement_mm)
        assert r["joints_deg"] == pytest.approx(x.joints_deg)
        assert dt.datetime.fromisoformat(r["measured_at"]) == x.measured_at
    log = rig.log.read_text()
    assert "connected (Basic256Sha256_SignAndEncrypt)" in log
    # the operator stops the cell: the flag reaches the PLC's node, and is released again
    assert op.patch(f"/api/v1/cells/{cell['cell_id']}", json={"stop_flag": True}).is_success
    wait_until(lambda: rig.plc.read("stop_flag") is True, "stop flag on the PLC", rig.bridge_dead)
    assert op.patch(f"/api/v1/cells/{cell['cell_id']}", json={"stop_flag": False}).is_success
    wait_until(lambda: rig.plc.read("stop_flag") is False, "stop flag cleared", rig.bridge_dead)
    assert rig.plc.read("service_unreachable") is False
    assert rig.stop_bridge() == 0
