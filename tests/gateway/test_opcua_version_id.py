"""The program interlock over OPC UA, against a real ``multical serve`` (SQLite), the PLC
simulator (a real asyncua server) and the bridge (``multical gateway opcua``): an OPC UA
client of the PLC reads ``Robot.ParameterVersionId``, the active parameter version's id; a
newer version activated through the API reaches it (and ``Robot.ParameterVersion``, its
number) while the robot produces, as the gateway status says it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import pytest
from asyncua.sync import Client

from multical.cell import CellConfig
from multical.gateway.nodes import NAMESPACE_URI, NodeMap, string_id
from tests.app.programs.targets import calibrations
from tests.support.api import ok
from tests.support.opcua import PASSWORD, Rig
from tests.support.waits import wait_until

pytestmark = pytest.mark.slow  # the bridge against a live `multical serve`

CELL = CellConfig(seed=5, time_scale=50.0, production_s=0.0, target_s=1.0)
NODES = NodeMap()


@pytest.fixture(scope="module")
def live(admin_service: dict[str, Any]) -> dict[str, Any]:
    return admin_service


class PlcClient:
    """An OPC UA client of the PLC (an HMI, the PLC's own program): reads nodes by path."""

    def __init__(self, endpoint: str) -> None:
        self.client = Client(endpoint)
        self.client.set_user("multical")
        self.client.set_password(PASSWORD)
        try:
            self.client.connect()
        except BaseException:
            self.client.tloop.stop()  # its thread would keep the test process alive
            raise
        self.ns = self.client.get_namespace_index(NAMESPACE_URI)

    def read(self, path: str) -> Any:
        return self.client.get_node(string_id(path, self.ns)).read_value()

    def close(self) -> None:
        self.client.disconnect()


def test_the_plc_sees_the_active_version_id_change_while_the_robot_produces(
    live: dict[str, Any], rigs: list[Rig], tmp_path: Path
) -> None:
    op: httpx.Client = live["op"]
    cell = ok(op.post("/api/v1/cells", json={"name": "version-id"}))["id"]
    robot = ok(op.post("/api/v1/robots", json={"cell_id": cell, "name": "version-id-r"}))["id"]
    rod = CELL.rod
    ok(op.post("/api/v1/rods", json={"cell_id": cell, "l1_mm": rod.l1_mm, "l2_mm": rod.l2_mm,
                                      "gamma_deg": rod.gamma_deg}))  # fmt: skip
    token = ok(op.post(f"/api/v1/cells/{cell}/gateway-tokens", json={"name": "gw"}))["token"]
    gw = httpx.Client(
        base_url=live["server"].url, headers={"Authorization": f"Bearer {token}"}, timeout=30
    )
    versions = f"/api/v1/robots/{robot}/parameter-versions"
    v1_result, v2_result = calibrations()
    v1 = ok(op.post(versions, json={"result": v1_result}))
    v2 = ok(op.post(versions, json={"result": v2_result}))
    ok(op.post(f"/api/v1/parameter-versions/{v1['id']}/activate"))
    assert ok(gw.get("/api/v1/gateway/status"))["parameter_version_id"] == v1["id"]

    # a PLC whose program is in a production cycle: the robot produces throughout
    rig = Rig(tmp_path / "rig", CELL, live["server"].url, token, security="None")
    rigs.append(rig)
    rig.plc.force_state = "producing"
    rig.start_bridge()
    plc = PlcClient(rig.endpoint)
    try:
        id_node, number_node = NODES.parameter_version_id, NODES.parameter_version
        wait_until(lambda: plc.read(id_node) == v1["id"], "v1's id on the PLC",
                   alive=rig.bridge_dead)  # fmt: skip
        wait_until(lambda: plc.read(number_node) == v1["version"], "v1's number on the PLC",
                   alive=rig.bridge_dead)  # fmt: skip
        wait_until(
            lambda: ok(op.get(f"/api/v1/cells/{cell}"))["robot_state"] == "busy",
            "the service hears the robot busy",
            alive=rig.bridge_dead,
        )
        # a newer version activated while the robot produces: the PLC sees its id before
        # the cycle ends, and the number with it
        ok(op.post(f"/api/v1/parameter-versions/{v2['id']}/activate"))
        assert ok(gw.get("/api/v1/gateway/status"))["parameter_version_id"] == v2["id"]
        assert v2["id"] != v1["id"]
        wait_until(lambda: plc.read(id_node) == v2["id"], "v2's id on the PLC",
                   alive=rig.bridge_dead)  # fmt: skip
        wait_until(lambda: plc.read(number_node) == v2["version"], "v2's number on the PLC",
                   alive=rig.bridge_dead)  # fmt: skip
        assert plc.read(NODES.robot_state) == "producing"
        assert ok(op.get(f"/api/v1/cells/{cell}"))["robot_state"] == "busy"
        assert f"parameter version {v2['version']}" in rig.log.read_text()
    finally:
        plc.close()
        gw.close()
