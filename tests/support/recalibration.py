"""A recalibration run against a live ``multical serve``: the server with an admin's bearer
client, a cell provisioned for a virtual cell's config, the cell's gateway as a thread, and
the operator's loop that mounts where asked until the recalibration awaits approval."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from multical.cell import CellConfig, VirtualCell
from tests.support.api import ok
from tests.support.databases import new_database
from tests.support.liveserver import LiveServer, multical


@dataclass
class LiveAdmin:
    server: LiveServer
    op: httpx.Client  # bearer token of an admin
    username: str
    password: str


@contextmanager
def live_admin(folder: Path, username: str, password: str) -> Iterator[LiveAdmin]:
    """``multical serve`` on a fresh SQLite database in ``folder``, an admin made with the
    admin CLI and a client carrying that admin's API token."""
    server = LiveServer(new_database("sqlite", folder), folder)
    try:
        env = server.env
        multical(env, "admin", "create-user", username, "--role", "admin", "--password-stdin",
                 stdin=password + "\n")  # fmt: skip
        token = multical(env, "admin", "create-token", "--user", username).split()[-1]
        with httpx.Client(
            base_url=server.url, headers={"Authorization": f"Bearer {token}"}, timeout=120
        ) as op:
            yield LiveAdmin(server, op, username, password)
    finally:
        server.stop()


def provision(op: httpx.Client, config: CellConfig, name: str) -> tuple[dict[str, Any], str]:
    """A cell, a nominal TX90, the config's rod and fixture (the installed pose known to a
    few mm) and a gateway token: the robot and the token."""
    cell = ok(op.post("/api/v1/cells", json={"name": name}))
    robot = ok(op.post("/api/v1/robots", json={"cell_id": cell["id"], "name": "tx90"}))
    rod = config.rod
    ok(op.post("/api/v1/rods", json={"cell_id": cell["id"], "l1_mm": rod.l1_mm,
                                      "l2_mm": rod.l2_mm, "gamma_deg": rod.gamma_deg}))  # fmt: skip
    T = np.asarray(config.T_base_W)
    ok(op.post("/api/v1/fixtures", json={
        "cell_id": cell["id"],
        "positions_mm": np.asarray(config.fixture_W_mm).tolist(),
        "home_position": 1,
        "base_origin_mm": (T[:3, 3] + [2.0, -1.5, 1.0]).tolist(),
        "base_yaw_deg": float(np.rad2deg(np.arctan2(T[1, 0], T[0, 0]))) + 0.3,
    }))  # fmt: skip
    gw = ok(op.post(f"/api/v1/cells/{cell['id']}/gateway-tokens", json={"name": "gw"}))
    return robot, str(gw["token"])


class CellGateway(threading.Thread):
    """The cell's gateway: reports the robot idle (mounts wait for that report), polls
    next-job and runs every job on the virtual cell; the job ids it was handed."""

    def __init__(self, cell: VirtualCell) -> None:
        super().__init__(daemon=True)
        self.cell, self.stop = cell, threading.Event()
        self.error: BaseException | None = None
        self.jobs: list[int] = []

    def run(self) -> None:
        client = self.cell.client
        assert client is not None
        try:
            while not self.stop.is_set():
                client.heartbeat("idle")
                job = client.next_job()
                if job is None:
                    self.stop.wait(0.3)  # the gateway's poll period
                    continue
                self.jobs.append(int(job["job_id"]))
                self.cell.run_job(job)
        except BaseException as exc:  # reported by the test
            self.error = exc

    def halt(self) -> None:
        self.stop.set()
        self.join(timeout=60)
        assert self.error is None, self.error


def operate_until_approval(
    op: httpx.Client, recal_id: int, deadline_s: float
) -> tuple[dict[str, Any], list[str], list[int]]:
    """Confirm each mount once the cell has stopped for it, until the recalibration awaits
    approval: its last answer, the states seen (each once per stretch) and the positions
    mounted. ``deadline_s`` only stops a hung test; the loop waits on the state."""
    seen: list[str] = []
    mounted: list[int] = []
    end = time.monotonic() + deadline_s
    r: dict[str, Any] = {}
    while time.monotonic() < end:
        r = ok(op.get(f"/api/v1/recalibrations/{recal_id}"))
        if not seen or seen[-1] != r["state"]:
            seen.append(r["state"])
        if r["state"] == "awaiting_mount" and not r["mount_waiting"]:
            mounted.append(r["current_position"])
            ok(op.post(f"/api/v1/recalibrations/{recal_id}/confirm-mount",
                        json={"position": r["current_position"]}))  # fmt: skip
        elif r["state"] == "awaiting_approval":
            return r, seen, mounted
        assert r["state"] not in ("failed", "cancelled", "rejected", "active"), r
        time.sleep(0.2)  # a poll period
    raise AssertionError(f"recalibration {recal_id} did not reach awaiting_approval: {r}")
