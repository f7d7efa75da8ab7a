"""A virtual cell through the OPC UA path, in one process: the PLC simulator and the bridge.

:class:`OpcuaCell` has the :class:`~multical.cell.virtual.VirtualCell` interface a plant
runner uses (``run(stop_event=)``, ``t_s``, ``truth_at``, ``accuracy_mm``, ``nominal_rows``,
``physics``, ``counters``), so ``multical demo --opcua`` can put one of its cells behind
OPC UA: the simulator serves the cell's physics (Sign & Encrypt, a user and a password, the
bridge's certificate trusted) and the bridge runs the gateway contract against the service.
"""

from __future__ import annotations

import asyncio
import secrets
import socket
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from multical.cell.config import CellConfig
from multical.cell.jobs import CellCounters
from multical.cell.physics import Accuracy, CellPhysics
from multical.cell.truth import TruthAt
from multical.gateway.bridge import Bridge
from multical.gateway.config import BridgeConfig, PlcConfig, Timing
from multical.gateway.security import make_certificate
from multical.gateway.simulator import PlcSimulator, SimulatorConfig, SimulatorThread


class StopEvent(Protocol):
    def is_set(self) -> bool: ...


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class OpcuaCell:
    """config : the cell (its physics and cycle); url, token : the service and the cell's
    gateway token; folder : certificates and the journal; timing : the bridge's (default:
    1 s heartbeats and polls, 20 ms publishing); log : the bridge's event lines."""

    def __init__(
        self,
        config: CellConfig,
        url: str,
        token: str,
        folder: str | Path,
        timing: Timing | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.config = config
        folder = Path(folder)
        port = free_port()
        endpoint = f"opc.tcp://127.0.0.1:{port}"
        password = secrets.token_urlsafe(16)
        certs = make_certificate(folder / "bridge-certs", "urn:multical:gateway", "MultiCal")
        self.plc = PlcSimulator(
            config,
            SimulatorConfig(
                endpoint=endpoint,
                cert_dir=folder / "plc-certs",
                users={"multical": password},
            ),
        )
        self.plc.trust([certs.certificate])
        self.endpoint = endpoint
        self.bridge = Bridge(
            BridgeConfig(
                url=url,
                token=token,
                plc=PlcConfig(
                    endpoint,
                    "Basic256Sha256_SignAndEncrypt",
                    certs.certificate,
                    certs.private_key,
                    self.plc.server_certificate,
                    user="multical",
                    password=password,
                ),
                journal=folder / "bridge.journal",
                timing=timing or Timing(heartbeat_s=1.0, poll_s=1.0, publish_ms=20.0),
                batch_size=config.batch_size or 10,
            ),
            log=self._log,
        )
        self._user_log = log or (lambda line: None)
        # commissioning happens before production starts: the clock is held until the
        # first check (the baseline) has run, then runs at the cell's time scale
        self.plc.clock_rate = 0.0

    def _log(self, line: str) -> None:
        if self.plc.clock_rate == 0.0 and " check @" in line and ": completed" in line:
            self.plc.clock_rate = self.config.time_scale
        self._user_log(line)

    # -- VirtualCell's interface -----------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self.plc.sim.t_s

    @property
    def physics(self) -> CellPhysics:
        return self.plc.sim.physics

    @property
    def counters(self) -> CellCounters:
        return self.bridge.counters

    def truth_at(self, t_s: float | None = None) -> TruthAt:
        return self.plc.sim.truth_at(t_s)

    def accuracy_mm(self, model: Any, t_s: float | None = None) -> Accuracy:
        return self.plc.sim.accuracy_mm(model, t_s)

    def nominal_rows(self) -> list[dict[str, float]]:
        return self.plc.sim.nominal_rows()

    def run(
        self, duration_s: float | None = None, stop_event: StopEvent | None = None
    ) -> CellCounters:
        """Serve the PLC and run the bridge until ``stop_event`` is set (``duration_s``:
        simulated seconds, checked once a second)."""
        sim = SimulatorThread(self.plc)
        sim.start()
        t_end = None if duration_s is None else self.t_s + duration_s

        async def main() -> None:
            stop = asyncio.Event()

            async def watch() -> None:
                while not stop.is_set():
                    if (stop_event is not None and stop_event.is_set()) or (
                        t_end is not None and self.t_s >= t_end
                    ):
                        stop.set()
                    await asyncio.sleep(0.2)

            watcher = asyncio.create_task(watch())
            try:
                await self.bridge.run(stop)
            finally:
                watcher.cancel()

        try:
            asyncio.run(main())
        finally:
            sim.close()
        return self.bridge.counters


def run_in_thread(cell: OpcuaCell, stop: threading.Event) -> threading.Thread:
    """``cell.run(stop_event=stop)`` in a daemon thread, started."""
    t = threading.Thread(target=cell.run, kwargs={"stop_event": stop}, daemon=True)
    t.start()
    return t
