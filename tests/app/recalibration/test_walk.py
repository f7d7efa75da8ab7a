"""The walk from "propose" to "active parameters" (docs/conventions.md), run: ``multical
serve`` as a subprocess (its embedded task worker), a virtual cell as the cell's gateway
through the gateway routes, and an operator over the REST API take one recalibration from
``POST /api/v1/recalibrations`` to its approval. Each step is checked by what it left behind:
the states in their order, a measuring job per position done by the gateway, the session's
readings, the candidate version and its verdict, and after the approval the robot's active
parameters."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from multical.cell import FIXTURE_W_MM, CellConfig, GatewayClient, VirtualCell
from tests.support.api import ok
from tests.support.recalibration import (
    CellGateway,
    LiveAdmin,
    live_admin,
    operate_until_approval,
    provision,
)

pytestmark = pytest.mark.slow  # a live server and a recalibration: about a minute

DEADLINE_S = 900.0  # waits end on a state; this only stops a hung test
PASSWORD = "walker-password-1"
# the walk's states in their order (app/models/jobs.py): mount, measure, solve per position
ORDER = ["planning", "awaiting_mount", "measuring", "solving", "validating",
         "awaiting_approval", "active"]  # fmt: skip


def _all(op: httpx.Client, path: str, **params: Any) -> list[dict[str, Any]]:
    items: list[dict[str, Any]] = []
    while True:
        page = ok(op.get(path, params={**params, "limit": 100, "offset": len(items)}))
        items += page["items"]
        if len(items) >= page["total"]:
            return items


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveAdmin]:
    with live_admin(tmp_path_factory.mktemp("walk-live"), "walker", PASSWORD) as admin:
        yield admin


def test_the_walk_from_propose_to_active_parameters(live: LiveAdmin) -> None:
    op = live.op
    config = CellConfig(seed=5, time_scale=1e6, fixture_W_mm=FIXTURE_W_MM.copy())
    robot, token = provision(op, config, "walk")
    assert robot["active_parameter_version_id"] is None  # nominal until the walk's end
    gateway = CellGateway(VirtualCell(config, GatewayClient(live.server.url, token)))
    gateway.start()
    try:
        proposed = ok(
            op.post(
                "/api/v1/recalibrations", json={"robot_id": robot["id"], "n_configurations": 10}
            )
        )
        rid = proposed["id"]
        r, seen, mounted = operate_until_approval(op, rid, DEADLINE_S)
        approved = ok(op.post(f"/api/v1/recalibrations/{rid}/approve"))
    finally:
        gateway.halt()

    # the states in the walk's order (a poll may miss a short one, never reorder them)
    assert seen[0] in ("planning", "awaiting_mount") and "awaiting_mount" in seen, seen
    assert all(ORDER.index(a) <= ORDER.index(b) or b == "awaiting_mount"
               for a, b in itertools.pairwise(seen)), seen  # fmt: skip
    assert approved["state"] == "active"
    # every position mounted once, in the planned order, and measured by the gateway
    assert mounted == r["position_order"] and r["step"] == len(mounted), (mounted, r)
    jobs = [j for j in _all(op, "/api/v1/jobs", cell_id=robot["cell_id"])
            if j["recalibration_id"] == rid]  # fmt: skip
    measuring = [j for j in jobs if j["kind"] == "calibration"]
    assert sorted(j["position"] for j in measuring) == sorted(mounted), jobs
    assert all(j["session_id"] == r["session_id"] for j in measuring), jobs
    assert [j["kind"] for j in jobs if j not in measuring] == ["check"], jobs  # the validation
    assert all(j["state"] == "completed" for j in jobs), [(j["id"], j["state"]) for j in jobs]
    assert {j["id"] for j in jobs} <= set(gateway.jobs)  # each handed out by next-job
    # the session holds every reading the plan expected, from the gateway's jobs
    progress = r["progress"]
    assert progress["positions_done"] == progress["positions_total"] == len(mounted)
    assert progress["readings"] == progress["readings_expected"] > 0, progress
    readings = _all(op, f"/api/v1/sessions/{r['session_id']}/readings")
    assert len(readings) >= progress["readings_expected"]
    assert {x["position"] for x in readings} == set(mounted)
    # the solve gave a candidate, validated against the robot's warning level
    assert r["candidate_version_id"] is not None and r["verdict"] is not None, r
    assert r["validation"], r
    # the approval made it the robot's active parameters
    version = ok(op.get(f"/api/v1/parameter-versions/{r['candidate_version_id']}"))
    assert version["status"] == "active" and version["approved_by_id"] is not None, version
    assert version["session_id"] == r["session_id"]
    after = ok(op.get(f"/api/v1/robots/{robot['id']}"))
    assert after["active_parameter_version_id"] == version["id"]
    diff = ok(op.get(f"/api/v1/parameter-versions/{version['id']}/diff"))
    assert diff["max_abs_length_mm"] > 0 or diff["max_abs_angle_deg"] > 0, diff  # identified
