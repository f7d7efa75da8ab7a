"""A check through the OPC UA bridge against the same check through the REST virtual cell.

One ``multical serve`` (SQLite, a subprocess) and two cells provisioned on it. Each round
creates one check job of ``--targets`` targets for each cell and runs it, in a shuffled
order:

- **REST virtual cell** (baseline): :meth:`multical.cell.VirtualCell.run_job`, the physics
  and the gateway client in this process;
- **OPC UA**: the PLC simulator (a real asyncua server, Basic256Sha256 Sign & Encrypt, the
  same physics) and the bridge's job run (:meth:`multical.gateway.bridge.Bridge.run_job`:
  the move handshake per target over a live session, then the same JobRunner posts).

Both have simulated time at x1e6 (a move is microseconds of wall time), post one batch per
job and stamp with the system clock; what differs is the transport to the robot. Wall time
is from the offer to the server's answer to ``complete``; CPU is this process's (physics +
gateway; for OPC UA the simulator's server too) and the server's (psutil), per check. Every
check is verified afterwards: the server holds exactly one reading per target.

    .venv/bin/python bench/opcua.py              # 7 rounds of 25 targets
    .venv/bin/python bench/opcua.py --quick      # 2 rounds
"""

from __future__ import annotations

import argparse
import asyncio
import atexit
import os
import platform
import random
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.demo.plant import provision_cell  # noqa: E402
from app.system.process import ServeProcess, run_multical  # noqa: E402
from multical.cell import CellConfig, GatewayClient, VirtualCell  # noqa: E402
from multical.gateway.bridge import Bridge  # noqa: E402
from multical.gateway.config import BridgeConfig, PlcConfig, Timing  # noqa: E402
from multical.gateway.security import make_certificate  # noqa: E402
from multical.gateway.simulator import PlcSimulator, SimulatorConfig, SimulatorThread  # noqa: E402
from multical.kinematics.transforms import apply_T  # noqa: E402
from multical.simulate.session import reach_datum  # noqa: E402

CELL = {"time_scale": 1e6, "production_s": 0.0, "target_s": 6.0}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _targets(vc: VirtualCell, k: int, seed: int) -> list[list[float]]:
    p = vc.physics
    datum = apply_T(p.T_base_W, p.fixture_W_mm[0])
    q = reach_datum(p.robot, p.nominal_tcp_mdh, datum, k, np.random.default_rng(seed))
    return np.round(np.rad2deg(q), 6).tolist()


class BridgeThread:
    """The bridge's PLC session and job runs on an event loop of their own thread."""

    def __init__(self, bridge: Bridge) -> None:
        self.bridge = bridge
        self.loop = asyncio.new_event_loop()
        self.stop = asyncio.Event()
        threading.Thread(target=self.loop.run_forever, daemon=True).start()
        self._call(self._start)

    def _call(self, fn: Any, *args: Any) -> Any:
        return asyncio.run_coroutine_threadsafe(fn(*args), self.loop).result(300)

    async def _start(self) -> None:
        self.bridge._loop = asyncio.get_running_loop()
        self.task = asyncio.create_task(self.bridge.plc.run(self.stop))
        await asyncio.wait_for(self.bridge.plc.connected.wait(), 60)

    def run_job(self, job: dict[str, Any]) -> Any:
        return self._call(self.bridge.run_job, job)

    def close(self) -> None:
        async def end() -> None:
            self.stop.set()
            await self.task

        self._call(end)
        self.loop.call_soon_threadsafe(self.loop.stop)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--targets", type=int, default=25)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    rounds = 2 if args.quick else args.rounds
    tmp = Path(tempfile.mkdtemp(prefix="bench-opcua-"))
    env = dict(
        os.environ,
        MULTICAL_DATABASE_URL=f"sqlite:///{tmp / 'db.sqlite3'}",
        MULTICAL_DATA_DIR=str(tmp),
        MULTICAL_ENVIRONMENT="test",
        MULTICAL_SECRET_KEY="bench-secret-0123456789",
    )
    run_multical(env, "admin", "migrate")
    run_multical(
        env,
        "admin",
        "create-user",
        "boss",
        "--role",
        "admin",
        "--password-stdin",
        stdin="bench-password-1\n",
    )
    admin = run_multical(env, "admin", "create-token", "--user", "boss").split()[-1]
    server = ServeProcess(
        env, tmp / "serve.log", _free_port(), "--no-migrate", "--log-level", "warning"
    )
    atexit.register(server.proc.terminate)  # whatever fails below, the server goes too
    server.wait_healthy(120)
    sproc = psutil.Process(server.proc.pid)
    op = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {admin}"}, timeout=60)
    config = CellConfig(seed=1, **CELL)  # type: ignore[arg-type]
    _, _, rest_token = provision_cell(op, "bench-rest", config, interval_s=31_000_000)
    opc_cell, _, opc_token = provision_cell(op, "bench-opcua", config, interval_s=31_000_000)
    rest_cell_id = next(
        c["id"] for c in op.get("/api/v1/cells").json()["items"] if c["name"] == "bench-rest"
    )

    vc = VirtualCell(config, GatewayClient(server.url, rest_token))
    port = _free_port()
    certs = make_certificate(tmp / "bridge", "urn:multical:gateway", "bench")
    plc = PlcSimulator(
        config,
        SimulatorConfig(
            endpoint=f"opc.tcp://127.0.0.1:{port}", cert_dir=tmp / "plc", users={"mc": "pw"}
        ),
    )
    plc.trust([certs.certificate])
    sim = SimulatorThread(plc)
    sim.start()
    bcfg = BridgeConfig(
        url=server.url,
        token=opc_token,
        plc=PlcConfig(
            f"opc.tcp://127.0.0.1:{port}",
            "Basic256Sha256_SignAndEncrypt",
            certs.certificate,
            certs.private_key,
            plc.server_certificate,
            user="mc",
            password="pw",
        ),
        timing=Timing(publish_ms=10.0, poll_s=0.05),
        batch_size=args.targets,
    )
    bridge = BridgeThread(Bridge(bcfg))

    def run(which: str, seed: int) -> dict[str, float]:
        cid = rest_cell_id if which == "rest" else opc_cell["id"]
        body = {
            "cell_id": cid,
            "kind": "check",
            "targets": [{"joints_deg": q} for q in _targets(vc, args.targets, seed)],
        }
        job = op.post("/api/v1/jobs", json=body).json()
        client = vc.client if which == "rest" else bridge.bridge.client
        assert client is not None
        offer = client.next_job()
        assert offer is not None and offer["job_id"] == job["id"], offer
        s0, c0, w0 = sproc.cpu_times(), time.process_time(), time.perf_counter()
        rep = vc.run_job(offer) if which == "rest" else bridge.run_job(offer)
        w1, c1, s1 = time.perf_counter(), time.process_time(), sproc.cpu_times()
        assert rep.state == "completed", rep
        stored = op.get(
            f"/api/v1/sessions/{job['session_id']}/readings", params={"limit": 500}
        ).json()["items"]
        ids = sorted(r["target_id"] for r in stored)
        assert ids == sorted({r["target_id"] for r in stored}) and len(ids) == args.targets
        return {
            "wall_s": w1 - w0,
            "cpu_s": c1 - c0,
            "server_cpu_s": (s1.user + s1.system) - (s0.user + s0.system),
        }

    results: dict[str, list[dict[str, float]]] = {"rest": [], "opcua": []}
    try:
        run("rest", 999)  # warm-up, untimed
        run("opcua", 999)
        for r in range(rounds):
            order = ["rest", "opcua"]
            random.Random(r).shuffle(order)
            for which in order:
                results[which].append(run(which, r))
    finally:
        bridge.close()
        sim.close()
        server.proc.terminate()
        server.proc.wait(30)

    def med(which: str, key: str) -> float:
        return statistics.median(x[key] for x in results[which])

    ratios = [
        o["wall_s"] / r["wall_s"] for o, r in zip(results["opcua"], results["rest"], strict=True)
    ]
    cpu_ratios = [
        o["cpu_s"] / max(r["cpu_s"], 1e-9)
        for o, r in zip(results["opcua"], results["rest"], strict=True)
    ]
    k = args.targets
    print(
        f"\n{rounds} rounds, checks of {k} targets, one batch each; {platform.python_version()}, "
        f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}\n"
    )
    head = "| path | wall per check, s | CPU here, s | server CPU, s | readings/s |"
    print(head)
    print("| --- | --- | --- | --- | --- |")
    for which, name in (
        ("rest", "REST virtual cell (baseline)"),
        ("opcua", "OPC UA bridge + PLC simulator, Sign & Encrypt"),
    ):
        print(
            f"| {name} | {med(which, 'wall_s'):.3f} | {med(which, 'cpu_s'):.3f} | "
            f"{med(which, 'server_cpu_s'):.3f} | {k / med(which, 'wall_s'):.0f} |"
        )
    print(
        f"\nOPC UA / REST: wall x{statistics.median(ratios):.2f} "
        f"(p10-p90 {np.percentile(ratios, 10):.2f}-{np.percentile(ratios, 90):.2f}), "
        f"CPU x{statistics.median(cpu_ratios):.2f}; "
        f"{1000 * med('opcua', 'wall_s') / k:.1f} ms per target through the handshake"
    )


if __name__ == "__main__":
    main()
