"""The live demo plant behind ``multical demo`` (docs/operations.md, "The demo plant").

``multical serve`` as a subprocess on SQLite in the demo's data folder; an admin ``demo``;
three cells, each a :class:`~multical.cell.virtual.VirtualCell` in a thread speaking the
gateway contract with time accelerated: ``slow-drift`` and ``fast-drift`` (MDH drift of joints
2 and 3) and ``bumped`` (the device is knocked by 0.63 mm three simulated hours after its
commissioning). Each cell is commissioned with a recalibration (a virtual operator confirms
the mounts and approves); then checks run at intermissions, alarms are raised, recalibrations
are proposed, and either the virtual operator (``--auto-operator``) or a person in the
dashboard takes them through the five positions. At the end a JSON summary goes to stdout.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import httpx
import numpy as np

from app.system.process import ProcessError, ServeProcess, run_multical
from multical.cell.client import GatewayClient
from multical.cell.virtual import CellConfig, VirtualCell

USERNAME = "demo"
MARKER = "demo-plant.json"
N_CONFIGURATIONS = 20  # commissioning: 4 configurations a position (the API's minimum is 10)
TIMING: dict[str, float] = {
    "time_scale": 1200.0,  # simulated seconds per wall second: 1 wall minute = 20 h
    "production_s": 600.0,
    "intermission_s": 240.0,
    "poll_s": 20.0,
}
BUMP_AFTER_S = 3 * 3600.0  # the bumped cell's device is knocked this long after commissioning
BUMP_MM = (0.45, -0.4, 0.2)
TERMINAL = ("active", "rejected", "failed", "cancelled")


@dataclass(frozen=True)
class CellSpec:
    name: str
    story: str
    config: dict[str, Any]


CELLS = (
    CellSpec(
        "slow-drift",
        "joints 2/3 drift slowly (0.004 / -0.003 deg/h)",
        {"seed": 21, "drift_deg_per_h": {"theta2": 0.004, "theta3": -0.003}},
    ),
    CellSpec(
        "fast-drift",
        "joints 2/3 drift fast (0.02 / -0.016 deg/h): warning, alarm, recalibration",
        {"seed": 11, "drift_deg_per_h": {"theta2": 0.02, "theta3": -0.016}},
    ),
    CellSpec(
        "bumped",
        "the device is knocked by 0.63 mm 3 simulated hours after commissioning",
        {"seed": 12, "bump_mm": BUMP_MM},
    ),
)


@dataclass(frozen=True)
class DemoOptions:
    port: int = 8000
    data_dir: Path = Path("data/demo")
    password: str | None = None
    auto_operator: bool = False
    duration_s: float | None = None
    opcua: bool = False  # OPCUA_CELL through a PLC simulator and the OPC UA bridge


class DemoError(Exception):
    """Bad options or a plant that would not come up: one line for the user."""


@dataclass
class Cell:
    """One demo cell: its server-side ids and the virtual cell running in a thread."""

    spec: CellSpec
    cell_id: int
    robot_id: int
    vc: Any  # a VirtualCell, or a multical.gateway.cell.OpcuaCell (same interface)
    warning_mm: float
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


_T0 = time.monotonic()


def say(line: str) -> None:
    """Progress on stderr (stdout is the JSON summary)."""
    print(f"[{time.monotonic() - _T0:6.1f} s] {line}", file=sys.stderr, flush=True)


def ok(r: httpx.Response) -> Any:
    if not r.is_success:
        raise DemoError(f"{r.request.method} {r.request.url.path}: {r.status_code} {r.text[:300]}")
    return r.json()


# -- the server --------------------------------------------------------------------------------
def _prepare_data_dir(data_dir: Path) -> Path:
    """The demo's own folder: made if missing, a previous demo's replaced; anything else is
    refused (the demo never deletes data it did not make)."""
    data_dir = data_dir.resolve()
    if data_dir.exists():
        if not data_dir.is_dir():
            raise DemoError(f"--data-dir: {data_dir} is not a folder")
        if any(data_dir.iterdir()):
            if not (data_dir / MARKER).exists():
                raise DemoError(
                    f"--data-dir: {data_dir} holds files that are not a demo's; "
                    "give an empty or new folder"
                )
            shutil.rmtree(data_dir)
    data_dir.mkdir(parents=True, exist_ok=True)
    (data_dir / MARKER).write_text(json.dumps({"format": "multical.demo/1"}) + "\n")
    return data_dir


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def service_env(data_dir: Path) -> dict[str, str]:
    """The embedded default in data_dir, whatever the caller's environment points at."""
    env = dict(os.environ)
    for name in ("MULTICAL_DATABASE_URL", "MULTICAL_QUEUE_URL", "MULTICAL_HOST", "MULTICAL_PORT"):
        env.pop(name, None)
    env.update(
        MULTICAL_DATA_DIR=str(data_dir),
        MULTICAL_ENVIRONMENT="development",
        MULTICAL_WORKER="embedded",
    )
    return env


def _multical(env: dict[str, str], *args: str, stdin: str = "") -> str:
    try:
        return run_multical(env, *args, stdin=stdin)
    except ProcessError as exc:
        raise DemoError(str(exc)) from None


class Server(ServeProcess):
    """``multical serve`` in its own session (Ctrl-C reaches the demo, which stops it)."""

    def __init__(self, env: dict[str, str], data_dir: Path, port: int) -> None:
        super().__init__(
            env, data_dir / "server.log", port, "--no-migrate", "--log-level", "warning",
            new_session=True,
        )  # fmt: skip

    def wait_healthy(self, timeout_s: float = 90.0) -> None:
        try:
            super().wait_healthy(timeout_s)
        except ProcessError as exc:
            raise DemoError(str(exc)) from None


def api_client(url: str, password: str) -> httpx.Client:
    """Log in as the demo admin (what a person does in the dashboard) and make an API token."""
    with httpx.Client(base_url=url, timeout=60) as browser:
        login = ok(browser.post("/api/v1/auth/login", json={
            "username": USERNAME, "password": password,
        }))  # fmt: skip
        token = ok(browser.post(
            "/api/v1/tokens", json={"name": "demo-plant"},
            headers={"X-CSRF-Token": login["csrf_token"]},
        ))["token"]  # fmt: skip
    return httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=60)


# -- the cells ---------------------------------------------------------------------------------
def provision_cell(
    op: httpx.Client, name: str, config: CellConfig, interval_s: int = 1
) -> tuple[dict[str, Any], dict[str, Any], str]:
    """Over the operator API: cell, robot (nominal TX90), rod, fixture (its installed pose
    known to a few mm, as an installer measures it), a gateway token and a check schedule.
    Returns the cell and robot documents and the gateway token's secret."""
    cell = ok(op.post("/api/v1/cells", json={"name": name}))
    robot = ok(op.post("/api/v1/robots", json={"cell_id": cell["id"], "name": f"{name}-tx90"}))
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


OPCUA_CELL = "fast-drift"
"""The cell ``multical demo --opcua`` runs through the OPC UA path (docs/integration-opcua.md)."""


def arrange_cell(op: httpx.Client, url: str, spec: CellSpec, opcua_dir: Path | None = None) -> Cell:
    """A demo cell provisioned on the server; the virtual cell is built, not started
    (with ``opcua_dir``: behind a PLC simulator and the OPC UA bridge, files there)."""
    config = CellConfig(**spec.config, **TIMING)  # type: ignore[arg-type]
    cell, robot, secret = provision_cell(op, spec.name, config)

    def log(line: str) -> None:
        if "stop flag" in line or "unreachable" in line:
            say(f"{spec.name}: {line.strip()}")

    vc: Any = VirtualCell(config, GatewayClient(url, secret), log=log)
    if opcua_dir is not None:
        # imported here: asyncua is the optional `gateway` extra, needed only with --opcua
        from multical.gateway.cell import OpcuaCell

        vc = OpcuaCell(config, url, secret, opcua_dir / spec.name, log=log)
        say(f"{spec.name}: through OPC UA, PLC simulator on {vc.endpoint} (Sign & Encrypt)")
    return Cell(spec, cell["id"], robot["id"], vc, float(robot["warning_level_mm"]))


class Operator:
    """The virtual operator: for each recalibration handed to it, a thread that mounts the
    device where asked and approves what validates (or leaves a rejection to a person)."""

    def __init__(self, url: str, headers: dict[str, str], stop: threading.Event) -> None:
        self.url, self.headers, self.stop = url, headers, stop
        self.handled: set[int] = set()
        self.threads: list[threading.Thread] = []

    def take(self, recal_id: int) -> None:
        if recal_id in self.handled:
            return
        self.handled.add(recal_id)
        t = threading.Thread(target=self._operate, args=(recal_id,), daemon=True)
        t.start()
        self.threads.append(t)

    def _operate(self, recal_id: int) -> None:
        with httpx.Client(base_url=self.url, headers=self.headers, timeout=60) as op:
            while not self.stop.is_set():
                try:
                    r = ok(op.get(f"/api/v1/recalibrations/{recal_id}"))
                    if r["state"] == "awaiting_mount":
                        ok(op.post(
                            f"/api/v1/recalibrations/{recal_id}/confirm-mount",
                            json={"position": r["current_position"]},
                        ))  # fmt: skip
                    elif r["state"] == "awaiting_approval":
                        v = r.get("validation") or {}
                        if v.get("after_max_mm") is not None:
                            say(f"operator: approving recalibration {recal_id} "
                                f"(validated {v['after_max_mm']:.3f} mm max)")  # fmt: skip
                        ok(op.post(f"/api/v1/recalibrations/{recal_id}/approve"))
                    elif r["state"] in TERMINAL:
                        return
                except (DemoError, httpx.HTTPError) as exc:
                    say(f"operator: recalibration {recal_id}: {exc}")
                self.stop.wait(0.3)


# -- watching and the summary ------------------------------------------------------------------
def _all(op: httpx.Client, path: str, **params: Any) -> list[dict[str, Any]]:
    items: list[dict[str, Any]] = []
    while True:
        page = ok(op.get(path, params={**params, "limit": 500, "offset": len(items)}))
        items += page["items"]
        if not page["items"] or len(items) >= page["total"]:
            return items


@dataclass
class Watcher:
    """Polls the API: one line per alarm and recalibration event; hands recalibrations to the
    operator; records each approved one's true accuracy before and after (the truth now)."""

    op: httpx.Client
    cells: list[Cell]
    operator: Operator
    auto_operator: bool
    commissioning: set[int] = field(default_factory=set)
    alarm_seen: dict[int, tuple[str, str]] = field(default_factory=dict)
    recal_seen: dict[int, tuple[str, int | None]] = field(default_factory=dict)
    accuracy: dict[int, dict[str, Any]] = field(default_factory=dict)
    commissioned: set[int] = field(default_factory=set)  # robot ids

    def cell_of(self, robot_id: int | None) -> Cell | None:
        return next((c for c in self.cells if c.robot_id == robot_id), None)

    def poll(self) -> None:
        for a in _all(self.op, "/api/v1/alarms"):
            key = (a["level"], a["state"])
            if self.alarm_seen.get(a["id"]) != key:
                c = self.cell_of(a["robot_id"])
                verb = "raised" if a["id"] not in self.alarm_seen else a["state"]
                value = f" {a['value_mm']:.3f} mm" if a.get("value_mm") is not None else ""
                stop = ", stop flag set" if a["sets_stop_flag"] and verb == "raised" else ""
                say(f"{c.spec.name if c else a['cell_id']}: alarm {a['id']} {a['kind']} "
                    f"{a['level']} {verb}{value}{stop}")  # fmt: skip
                self.alarm_seen[a["id"]] = key
        for r in _all(self.op, "/api/v1/recalibrations"):
            key = (r["state"], r["current_position"])
            if self.recal_seen.get(r["id"]) != key:
                c = self.cell_of(r["robot_id"])
                why = "commissioning" if r["id"] in self.commissioning else (
                    f"alarm {r['alarm_id']}" if r["alarm_id"] else "requested"
                )  # fmt: skip
                at = f" (position {r['current_position']})" if r["current_position"] else ""
                say(f"{c.spec.name if c else r['cell_id']}: recalibration {r['id']} "
                    f"[{why}] {r['state']}{at}")  # fmt: skip
                self.recal_seen[r["id"]] = key
            if r["state"] == "active" and r["id"] not in self.accuracy and c is not None:
                self._record(c, r)
            if self.auto_operator and r["state"] not in TERMINAL:
                self.operator.take(r["id"])

    def _record(self, c: Cell, r: dict[str, Any]) -> None:
        t = c.vc.t_s
        path = f"/api/v1/robots/{c.robot_id}/parameter-versions"
        versions = {v["id"]: v for v in _all(self.op, path)}
        prev = r["previous_version_id"]
        before = c.vc.accuracy_mm(versions[prev]["mdh"] if prev else c.vc.nominal_rows(), t_s=t)
        after = c.vc.accuracy_mm(versions[r["candidate_version_id"]]["mdh"], t_s=t)
        v = r.get("validation") or {}
        if r["id"] in self.commissioning:
            self.commissioned.add(c.robot_id)
        self.accuracy[r["id"]] = {
            "id": r["id"],
            "cause": "commissioning" if r["id"] in self.commissioning else "alarm",
            "alarm_id": r["alarm_id"],
            "sim_time_h": round(t / 3600, 3),
            "true_before_mm": {"rms": before.rms_mm, "max": before.max_mm},
            "true_after_mm": {"rms": after.rms_mm, "max": after.max_mm},
            "validation_before_max_mm": v.get("before_max_mm"),
            "validation_after_max_mm": v.get("after_max_mm"),
        }
        say(f"{c.spec.name}: recalibration {r['id']} active; true accuracy "
            f"{before.max_mm:.3f} -> {after.max_mm:.3f} mm max")  # fmt: skip


def drain_checks(w: Watcher, timeout_s: float = 30.0) -> None:
    """Until every completed check job of the demo's cells is evaluated: the evaluation is a
    task that runs after the job completes, so the last one may still be queued."""
    deadline = time.monotonic() + timeout_s
    while True:
        waiting = 0
        for c in w.cells:
            done = _all(w.op, "/api/v1/jobs", cell_id=c.cell_id, state="completed")
            want = {
                j["id"]
                for j in done
                if j["kind"] == "check"
                and j["check_set_id"] is not None
                and j["purpose"] in ("check", "baseline")
            }
            have = {x["job_id"] for x in _all(w.op, f"/api/v1/robots/{c.robot_id}/checks")}
            waiting += len(want - have)
        if waiting == 0 or time.monotonic() > deadline:
            return
        time.sleep(0.3)


def summary(w: Watcher, wall_s: float, url: str, password: str, data_dir: Path) -> dict[str, Any]:
    alarms = _all(w.op, "/api/v1/alarms")
    recals = _all(w.op, "/api/v1/recalibrations")
    by_kind: dict[str, dict[str, int]] = {"robot": {}, "device": {}}
    for (kind, level), n in Counter((a["kind"], a["level"]) for a in alarms).items():
        by_kind.setdefault(kind, {})[level] = n
    cells = []
    for c in w.cells:
        checks = _all(w.op, f"/api/v1/robots/{c.robot_id}/checks")
        evaluated = [x for x in checks if not x["is_baseline"]]  # newest first
        last = evaluated[0] if evaluated else None
        mine = [r for r in recals if r["robot_id"] == c.robot_id]
        cells.append({
            "name": c.spec.name,
            "story": c.spec.story,
            "cell_id": c.cell_id,
            "robot_id": c.robot_id,
            "sim_time_h": round(c.vc.t_s / 3600, 3),
            "checks_run": len(evaluated),
            "alarms": [
                {"id": a["id"], "kind": a["kind"], "level": a["level"], "state": a["state"],
                 "value_mm": a["value_mm"]}
                for a in alarms if a["robot_id"] == c.robot_id
            ],
            "recalibrations": [
                w.accuracy.get(r["id"], {"id": r["id"], "state": r["state"],
                                         "alarm_id": r["alarm_id"]})
                for r in sorted(mine, key=lambda r: r["id"])
            ],
            "last_check": None if last is None else {
                "robot_drift_mm": last["robot_drift_mm"],
                "device_offset_mm": last["device_offset_mm"],
                "robot_level": last["robot_level"],
                "device_level": last["device_level"],
                "warning_mm": c.warning_mm,
                "robot_under_warning": (last["robot_drift_mm"] or 0.0) < c.warning_mm,
            },
            "error": c.error,
        })  # fmt: skip
    done = [x for x in w.accuracy.values()]
    return {
        "format": "multical.demo-summary/1",
        "url": url + "/",
        "login": {"username": USERNAME, "password": password},
        "data_dir": str(data_dir),
        "wall_s": round(wall_s, 1),
        "auto_operator": w.auto_operator,
        "checks_run": sum(c["checks_run"] for c in cells),
        "alarms": by_kind,
        "recalibrations_completed": {
            "commissioning": sum(x["cause"] == "commissioning" for x in done),
            "after_alarm": sum(x["cause"] == "alarm" for x in done),
        },
        "recalibrations_open": sum(r["state"] not in TERMINAL for r in recals),
        "cells": cells,
    }  # fmt: skip


# -- the command -------------------------------------------------------------------------------
def run(opts: DemoOptions) -> int:
    try:
        return _run(opts)
    except DemoError as exc:
        print(f"multical: error: {exc}", file=sys.stderr)
        return 2


def _run(opts: DemoOptions) -> int:
    password = opts.password or secrets.token_urlsafe(9)
    if len(password) < 8:
        raise DemoError("--password: use at least 8 characters")
    if opts.duration_s is not None and not opts.duration_s > 0:
        raise DemoError(f"--duration: is {opts.duration_s:g}; give seconds > 0")
    if not _port_free(opts.port):
        raise DemoError(f"--port: {opts.port} is in use on 127.0.0.1; give another")
    data_dir = _prepare_data_dir(opts.data_dir)
    env = service_env(data_dir)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    say(f"demo plant in {data_dir}: migrating, creating the admin {USERNAME!r}")
    _multical(env, "admin", "migrate")
    _multical(env, "admin", "create-user", USERNAME, "--role", "admin", "--password-stdin",
              stdin=password + "\n")  # fmt: skip
    server = Server(env, data_dir, opts.port)
    cells: list[Cell] = []
    operator_stop = threading.Event()
    try:
        server.wait_healthy()
        op = api_client(server.url, password)
        opcua = {OPCUA_CELL: data_dir / "opcua"} if opts.opcua else {}
        cells = [arrange_cell(op, server.url, spec, opcua.get(spec.name)) for spec in CELLS]
        operator = Operator(server.url, dict(op.headers), operator_stop)
        watcher = Watcher(op, cells, operator, opts.auto_operator)
        t_start = time.monotonic()
        for c in cells:
            c.start()
            r = ok(op.post("/api/v1/recalibrations", json={
                "robot_id": c.robot_id, "n_configurations": N_CONFIGURATIONS,
            }))  # fmt: skip
            watcher.commissioning.add(r["id"])
            operator.take(r["id"])  # commissioning is automatic in both modes
        say(f"dashboard: {server.url}/   login: {USERNAME} / {password}")
        for c in cells:
            say(f"  {c.spec.name}: {c.spec.story}")
        say("operator: " + ("virtual (--auto-operator)" if opts.auto_operator else
                            "you, in the dashboard (commissioning is automatic)"))  # fmt: skip
        deadline = None if opts.duration_s is None else t_start + opts.duration_s
        bumped = {c.spec.name: False for c in cells if "bump_mm" in c.spec.config}
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            if server.proc.poll() is not None:
                raise DemoError(f"the server exited: {server.tail()}")
            watcher.poll()
            for c in cells:
                # the knock is scripted after commissioning: the baseline is the unbumped device
                if (
                    c.spec.name in bumped
                    and not bumped[c.spec.name]
                    and (c.robot_id in watcher.commissioned)
                ):
                    c.vc.physics.bump_at_s = c.vc.t_s + BUMP_AFTER_S
                    bumped[c.spec.name] = True
                    say(f"{c.spec.name}: the device will be knocked at "
                        f"t={(c.vc.t_s + BUMP_AFTER_S) / 3600:.2f} h (simulated)")  # fmt: skip
            stop.wait(0.5)
        wall_s = time.monotonic() - t_start
        say("stopping the cells")
        operator_stop.set()
        for c in cells:
            c.halt()
        watcher.poll()
        drain_checks(watcher)
        doc = summary(watcher, wall_s, server.url, password, data_dir)
    finally:
        operator_stop.set()
        for c in cells:
            c.halt()
        say("stopping the server")
        server.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    print(json.dumps(_rounded(doc), indent=1))
    return 0


def _rounded(x: Any) -> Any:
    """Floats to 4 decimals (0.1 um) for a readable summary."""
    if isinstance(x, float):
        return round(x, 4)
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_rounded(v) for v in x]
    return x
