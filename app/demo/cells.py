"""The demo's three cells, a mixed fleet (a Universal Robots UR5e, a Staubli TX90 and a KUKA
KR 16): what each one's story is, how it is provisioned over the operator API (the robot
from its stored preset model), and its virtual cell running in a thread on the plant's
shared clock."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from app.clock import SharedClock
from app.demo.console import ok, say
from multical.cell.client import GatewayClient
from multical.cell.virtual import CellConfig, VirtualCell

TIME_SCALE = 1200.0  # simulated seconds per wall second: 1 wall minute = 20 h
# a cell's own time_scale sets only the size of its steps (heartbeat_wall_s x time_scale =
# 60 simulated s): the pace is the shared clock's (paced_sleep), fast or at a person's speed
TIMING: dict[str, float] = {
    "time_scale": 12.0,
    "heartbeat_wall_s": 5.0,
    "production_s": 600.0,
    "intermission_s": 240.0,
    "poll_s": 20.0,
}
BUMP_AFTER_S = 3 * 3600.0  # the bumped cell's device is knocked this long after commissioning
BUMP_MM = (0.45, -0.4, 0.2)


@dataclass(frozen=True)
class CellSpec:
    """commission_last: its commissioning starts once the others' are done (the UR's IK has
    no closed form: its pool takes the service's one worker minutes, which would hold the
    other cells' validations while their robots drift)."""

    name: str
    story: str
    config: dict[str, Any]
    commission_last: bool = False


CELLS = (
    CellSpec(
        "slow-drift",
        "a UR5e; joints 2/3 drift slowly (0.002 / -0.0015 deg/h)",
        {"seed": 21, "robot": "ur5e", "drift_deg_per_h": {"theta2": 0.002, "theta3": -0.0015}},
        commission_last=True,
    ),
    CellSpec(
        "fast-drift",
        "a TX90; joints 2/3 drift fast (0.02 / -0.016 deg/h): warning, alarm, recalibration",
        {"seed": 11, "drift_deg_per_h": {"theta2": 0.02, "theta3": -0.016}},
    ),
    CellSpec(
        "bumped",
        "a KR 16; the device is knocked by 0.63 mm 3 simulated hours after commissioning",
        {"seed": 12, "robot": "kuka_kr16", "bump_mm": BUMP_MM},
    ),
)
SHORT = {"staubli_tx90": "tx90", "ur5e": "ur5e", "kuka_kr16": "kr16"}


def provision_cell(
    op: httpx.Client, name: str, config: CellConfig, interval_s: int = 1
) -> tuple[dict[str, Any], dict[str, Any], str]:
    """Over the operator API: cell, robot (the nominal preset of ``config.robot``, stored as
    its robot model on first use), rod, fixture (its installed pose known to a few mm, as an
    installer measures it), a gateway token and a check schedule. Returns the cell and robot
    documents and the gateway token's secret."""
    cell = ok(op.post("/api/v1/cells", json={"name": name}))
    model = config.robot_model().model
    robot = ok(op.post("/api/v1/robots", json={
        "cell_id": cell["id"], "name": f"{name}-{SHORT.get(model, model)}", "model": model,
    }))  # fmt: skip
    rod = config.rod
    ok(op.post("/api/v1/rods", json={
        "cell_id": cell["id"], "l1_mm": rod.l1_mm, "l2_mm": rod.l2_mm, "gamma_deg": rod.gamma_deg,
    }))  # fmt: skip
    T_base_W = np.asarray(config.T_base_W)
    ok(op.post("/api/v1/fixtures", json={
        "cell_id": cell["id"],
        "positions_mm": np.asarray(config.fixture_W_mm).tolist(),
        "home_position": 1,
        "base_origin_mm": (T_base_W[:3, 3] + [2.0, -1.5, 1.0]).tolist(),
        "base_yaw_deg": float(np.rad2deg(np.arctan2(T_base_W[1, 0], T_base_W[0, 0]))) + 0.3,
    }))  # fmt: skip
    token = ok(op.post(f"/api/v1/cells/{cell['id']}/gateway-tokens", json={"name": "gateway"}))
    ok(op.post("/api/v1/schedules", json={"robot_id": robot["id"], "interval_s": interval_s}))
    return cell, robot, str(token["token"])


class PacedSleep:
    """A virtual cell's wall wait on the shared clock, so that the cell's simulated time is the
    plant's. The cell asks to wait ``wall_s`` at its own nominal scale, i.e. for ``wall_s x
    time_scale`` simulated seconds: this waits until the shared clock reaches the cell's time
    after that step. A cell that ran ahead (measuring moves its time on without waiting) waits
    for the clock. A cell left behind (slow answers on a busy machine) goes on without waiting
    and, once more than ``max_lag_s`` behind, is moved on to that lag: its checks are not
    skipped for a slow answer, and its physics (drift, the bump) stays within a cycle of the
    readings' measured_at. Re-reads the clock at least every ``recheck_s`` wall seconds, so a
    change of pace (a person's speed <-> fast) takes effect mid-step."""

    def __init__(
        self,
        clock: SharedClock,
        stop: threading.Event,
        recheck_s: float = 0.25,
        max_lag_s: float = 900.0,
    ) -> None:
        self.clock, self.stop = clock, stop
        self.recheck_s, self.max_lag_s = recheck_s, max_lag_s
        self.epoch = clock.now()  # the cell's t_s = 0
        self.vc: VirtualCell | None = None
        self.skipped_s = 0.0  # simulated time the cell was moved on, having fallen behind

    def elapsed_s(self) -> float:
        return (self.clock.now() - self.epoch).total_seconds()

    def __call__(self, wall_s: float) -> None:
        vc = self.vc
        if vc is None:
            raise RuntimeError("PacedSleep.vc: set the virtual cell it paces")
        step_s = wall_s * vc.config.time_scale
        lag_s = self.elapsed_s() - (vc.t_s + step_s)
        if lag_s > self.max_lag_s:
            vc.t_s += lag_s - self.max_lag_s  # the caller adds step_s: max_lag_s behind then
            self.skipped_s += lag_s - self.max_lag_s
        while lag_s < 0 and not self.stop.is_set():
            scale = self.clock.scale
            self.stop.wait(min(self.recheck_s, -lag_s / scale) if scale > 0 else self.recheck_s)
            lag_s = self.elapsed_s() - (vc.t_s + step_s)


@dataclass
class Cell:
    """One demo cell: its server-side ids and the virtual cell running in a thread."""

    spec: CellSpec
    cell_id: int
    robot_id: int
    vc: Any  # a VirtualCell, or a multical.gateway.cell.OpcuaCell (same interface)
    warning_mm: float
    sleep: PacedSleep | None  # None: an OPC UA cell keeps its own pace
    stop: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None
    error: str | None = None

    def start(self) -> None:
        def loop() -> None:
            try:
                self.vc.run(stop_event=self.stop)
            except Exception as exc:  # a cell that dies says why in the summary
                self.error = f"{type(exc).__name__}: {exc}"
                say(f"{self.spec.name}: the virtual cell stopped: {self.error}")

        self.thread = threading.Thread(target=loop, name=f"cell-{self.spec.name}", daemon=True)
        self.thread.start()

    def halt(self) -> None:
        self.stop.set()
        if self.thread is not None:
            self.thread.join(timeout=60)


OPCUA_CELL = "fast-drift"
"""The cell ``multical demo --opcua`` runs through the OPC UA path (docs/integration-opcua.md)."""


def arrange_cell(
    op: httpx.Client, url: str, spec: CellSpec, clock: SharedClock, opcua_dir: Path | None = None
) -> Cell:
    """A demo cell provisioned on the server; the virtual cell is built on the shared clock
    (its readings stamped with it, its waits paced by it), not started. With ``opcua_dir``:
    behind a PLC simulator and the OPC UA bridge (files there), on its own pace."""
    config = CellConfig(**spec.config, **TIMING)  # type: ignore[arg-type]
    cell, robot, secret = provision_cell(op, spec.name, config)

    def log(line: str) -> None:
        if "stop flag" in line or "unreachable" in line:
            say(f"{spec.name}: {line.strip()}")

    stop = threading.Event()
    warning_mm = float(robot["warning_level_mm"])
    if opcua_dir is not None:
        # imported here: asyncua is the optional `gateway` extra, needed only with --opcua
        from multical.gateway.cell import OpcuaCell

        ocell = OpcuaCell(config, url, secret, opcua_dir / spec.name, log=log)
        say(f"{spec.name}: through OPC UA, PLC simulator on {ocell.endpoint} (Sign & Encrypt)")
        return Cell(spec, cell["id"], robot["id"], ocell, warning_mm, None, stop)
    sleep = PacedSleep(clock, stop)
    vc = VirtualCell(config, GatewayClient(url, secret), log=log, sleep=sleep, now=clock.now)
    sleep.vc = vc
    return Cell(spec, cell["id"], robot["id"], vc, warning_mm, sleep, stop)
