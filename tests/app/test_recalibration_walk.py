"""The walk from "propose" to "active parameters" (issue 15, docs/conventions.md), measured:
the service runs in this process (uvicorn in a thread, its embedded task worker), every
Python call in its threads is recorded by a profiler, and one recalibration is taken from
its proposal to its approval with a virtual cell as the gateway. The app/ files whose
functions ran are compared with the table in docs/conventions.md: the domain files exactly,
the rest by kind (kernel, request plumbing, schemas). The walk starts at the proposal by the
API (an alarm's proposal adds the check's evaluation, in files of the same table)."""

from __future__ import annotations

import re
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import FrameType
from typing import Any

import httpx
import numpy as np
import pytest
import uvicorn
from liveserver import multical, service_env

from app.gateway import endpoints
from app.main import create_app
from app.migrate import upgrade
from app.settings import Settings
from multical.cell import FIXTURE_W_MM, CellConfig, GatewayClient, VirtualCell

pytestmark = pytest.mark.slow  # a recalibration under a profiler: a few minutes

ROOT = Path(__file__).resolve().parents[2]
APP = str(ROOT / "app") + "/"
DOC = ROOT / "docs" / "conventions.md"
DEADLINE_S = 900.0
SECRET = "test-secret-0123456789abcdef"
PASSWORD = "walker-password-1"
# what every request or task passes through whatever it does (docs/conventions.md: the kernel)
KERNEL = re.compile(
    r"^app/(models/.*|db|queue|audit|errors|deps|clock|schemas|pagination|settings)\.py$"
)
# the request plumbing around every route (authentication, limits, metrics, the recovery
# sweep the embedded worker runs every minute) and the wire types
PLUMBING = re.compile(r"^app/(main|auth/.*|system/.*|[a-z_]+/schemas)\.py$")


class Recorder:
    """A profiler for every thread: the app/ files (and functions) called while ``on``."""

    def __init__(self) -> None:
        self.on = False
        self.calls: dict[str, set[str]] = {}

    def __call__(self, frame: FrameType, event: str, arg: Any) -> None:
        if event == "call" and self.on:
            f = frame.f_code.co_filename
            if f.startswith(APP):
                self.calls.setdefault(f[len(str(ROOT)) + 1 :], set()).add(frame.f_code.co_name)


def _ok(r: httpx.Response) -> Any:
    assert r.is_success, (r.request.method, r.request.url, r.status_code, r.text)
    return r.json()


def _doc_walk() -> list[str]:
    """The files of the table under "The walk from" in docs/conventions.md."""
    text = DOC.read_text()
    section = text[text.index("### The walk from") :]
    section = section[: section.index("\n### ", 5)]
    return re.findall(r"^\| \d+ \| `([^`]+)` \|", section, flags=re.M)


@pytest.fixture(scope="module")
def server() -> Iterator[tuple[str, dict[str, str], Recorder]]:
    folder = Path(tempfile.mkdtemp(prefix="multical-walk-"))
    url = f"sqlite:///{folder / 'walk.sqlite3'}"
    upgrade(url)
    settings = Settings(
        environment="test",
        secret_key=SECRET,
        database_url=url,
        data_dir=folder,
        worker="embedded",
        viewer_enabled=False,
    )
    rec = Recorder()
    threading.setprofile(rec)  # every thread started from here on: server, consumer, pool
    # the gateway's worker pool is the process's: threads an earlier test of this process
    # started run without the profiler, so the walk gets a pool of its own, started under it
    pool, endpoints._THREADS = (
        endpoints._THREADS,
        ThreadPoolExecutor(max_workers=8, thread_name_prefix="gateway-walk"),
    )
    try:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = int(s.getsockname()[1])
        config = uvicorn.Config(create_app(settings), host="127.0.0.1", port=port,
                                log_level="warning")  # fmt: skip
        srv = uvicorn.Server(config)
        thread = threading.Thread(target=srv.run, daemon=True)
        thread.start()
        base = f"http://127.0.0.1:{port}"
        end = time.monotonic() + 300
        while time.monotonic() < end:
            try:
                if httpx.get(base + "/healthz", timeout=5).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.2)  # waiting for the server to be up (a state), with a deadline
        yield base, service_env(url, folder), rec
        srv.should_exit = True
        thread.join(timeout=60)
    finally:
        threading.setprofile(None)
        endpoints._THREADS.shutdown(wait=False)
        endpoints._THREADS = pool


def test_the_walk_from_propose_to_active_is_the_documented_one(
    server: tuple[str, dict[str, str], Recorder],
) -> None:
    base, env, rec = server
    multical(env, "admin", "create-user", "walker", "--role", "admin", "--password-stdin",
             stdin=PASSWORD + "\n")  # fmt: skip
    token = multical(env, "admin", "create-token", "--user", "walker").split()[-1]
    config = CellConfig(seed=5, time_scale=1e6, fixture_W_mm=FIXTURE_W_MM.copy())
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"},
                      timeout=120) as op:  # fmt: skip
        cell = _ok(op.post("/api/v1/cells", json={"name": "walk"}))
        robot = _ok(op.post("/api/v1/robots", json={"cell_id": cell["id"], "name": "tx90"}))
        _ok(op.post("/api/v1/rods", json={"cell_id": cell["id"], "l1_mm": 125, "l2_mm": 500,
                                          "gamma_deg": 90}))  # fmt: skip
        T = np.asarray(config.T_base_W)
        _ok(op.post("/api/v1/fixtures", json={
            "cell_id": cell["id"], "positions_mm": FIXTURE_W_MM.tolist(), "home_position": 1,
            "base_origin_mm": (T[:3, 3] + [2.0, -1.5, 1.0]).tolist(),
            "base_yaw_deg": float(np.rad2deg(np.arctan2(T[1, 0], T[0, 0]))) + 0.3,
        }))  # fmt: skip
        gw = _ok(op.post(f"/api/v1/cells/{cell['id']}/gateway-tokens", json={"name": "gw"}))
        vc = VirtualCell(config, GatewayClient(base, gw["token"]))
        stop = threading.Event()

        def gateway() -> None:
            client = vc.client
            assert client is not None
            while not stop.is_set():
                client.heartbeat("idle")  # a cell standing still: mounts wait for its report
                job = client.next_job()
                if job is None:
                    stop.wait(0.3)  # the gateway's poll period
                else:
                    vc.run_job(job)

        rec.on = True  # from the proposal ...
        body = {"robot_id": robot["id"], "n_configurations": 10}
        rid = _ok(op.post("/api/v1/recalibrations", json=body))["id"]
        t = threading.Thread(target=gateway, daemon=True)
        t.start()
        try:
            end = time.monotonic() + DEADLINE_S
            while time.monotonic() < end:
                r = _ok(op.get(f"/api/v1/recalibrations/{rid}"))
                if r["state"] == "awaiting_mount" and not r["mount_waiting"]:
                    _ok(op.post(f"/api/v1/recalibrations/{rid}/confirm-mount",
                                json={"position": r["current_position"]}))  # fmt: skip
                elif r["state"] == "awaiting_approval":
                    break
                assert r["state"] not in ("failed", "cancelled", "rejected"), r
                time.sleep(0.2)  # a poll period; the loop waits on the state
            assert r["state"] == "awaiting_approval", r
            assert _ok(op.post(f"/api/v1/recalibrations/{rid}/approve"))["state"] == "active"
        finally:
            rec.on = False  # ... to the active parameters
            stop.set()
            t.join(timeout=60)
    ran = set(rec.calls)
    kernel = {f for f in ran if KERNEL.match(f)}
    plumbing = {f for f in ran if PLUMBING.match(f)} - kernel
    domain = ran - kernel - plumbing
    documented = _doc_walk()
    for f in sorted(domain):
        print("walk:", f, sorted(rec.calls[f]), file=sys.stderr)
    print("kernel:", sorted(kernel), "plumbing:", sorted(plumbing), file=sys.stderr)
    assert domain == set(documented), {
        "ran, not documented": sorted(domain - set(documented)),
        "documented, not run": sorted(set(documented) - domain),
    }
    assert len(documented) == len(set(documented)) == 16  # the count the doc states
