"""The live demo plant behind ``multical demo`` (docs/operations.md, "The demo plant").

``multical serve`` as a subprocess on SQLite in the demo's data folder (:mod:`.server`); an
admin ``demo``; three cells (:mod:`.cells`), each a :class:`~multical.cell.virtual.VirtualCell`
in a thread speaking the gateway contract: ``slow-drift`` and ``fast-drift`` (MDH drift of
joints 2 and 3) and ``bumped`` (the device is knocked by 0.63 mm three simulated hours after
its commissioning). Server and cells run on one simulated clock (``app.clock.SharedClock`` in
the data folder): fast (a wall minute is 20 h), at real speed while a recalibration waits for
a person (:mod:`.watch`). Each cell is commissioned with a recalibration (the virtual operator,
:mod:`.operator`, confirms the mounts and approves); then checks run at intermissions, alarms
are raised, recalibrations are proposed, and either the virtual operator (``--auto-operator``)
or a person in the dashboard takes them through the five positions. At the end a JSON summary
goes to stdout.
"""

from __future__ import annotations

import json
import secrets
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from app.clock import SharedClock
from app.demo.cells import (
    BUMP_AFTER_S,
    CELLS,
    OPCUA_CELL,
    TIME_SCALE,
    Cell,
    arrange_cell,
    provision_cell,
)
from app.demo.console import DemoError, ok, say
from app.demo.operator import Operator
from app.demo.server import (
    CLOCK_FILE,
    USERNAME,
    Server,
    api_client,
    multical,
    port_free,
    prepare_data_dir,
    service_env,
)
from app.demo.watch import Watcher, drain_checks, summary

__all__ = ["DemoError", "DemoOptions", "provision_cell", "run"]
N_CONFIGURATIONS = 20  # commissioning: 4 configurations a position (the API's minimum is 10)


@dataclass(frozen=True)
class DemoOptions:
    port: int = 8000
    data_dir: Path = Path("data/demo")
    password: str | None = None
    auto_operator: bool = False
    duration_s: float | None = None
    opcua: bool = False  # OPCUA_CELL through a PLC simulator and the OPC UA bridge
    time_scale: float = TIME_SCALE  # the clock's fast pace (app.demo.watch)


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
    if not opts.time_scale >= 1:
        raise DemoError(f"--time-scale: is {opts.time_scale:g}; give 1 or more")
    if not port_free(opts.port):
        raise DemoError(f"--port: {opts.port} is in use on 127.0.0.1; give another")
    data_dir = prepare_data_dir(opts.data_dir)
    env = service_env(data_dir)
    clock = SharedClock.create(data_dir / CLOCK_FILE, scale=opts.time_scale)  # server + cells
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    say(f"demo plant in {data_dir}: migrating, creating the admin {USERNAME!r}")
    multical(env, "admin", "migrate")
    multical(env, "admin", "create-user", USERNAME, "--role", "admin", "--password-stdin",
              stdin=password + "\n")  # fmt: skip
    server = Server(env, data_dir, opts.port)
    cells: list[Cell] = []
    operator_stop = threading.Event()
    try:
        server.wait_healthy()
        op = api_client(server.url, password)
        opcua = {OPCUA_CELL: data_dir / "opcua"} if opts.opcua else {}
        cells = [arrange_cell(op, server.url, spec, clock, opcua.get(spec.name)) for spec in CELLS]
        operator = Operator(server.url, dict(op.headers), operator_stop, say)
        watcher = Watcher(op, cells, operator, opts.auto_operator, clock, opts.time_scale)
        t_start = time.monotonic()

        def commission(c: Cell) -> None:
            r = ok(op.post("/api/v1/recalibrations", json={
                "robot_id": c.robot_id, "n_configurations": N_CONFIGURATIONS,
            }))  # fmt: skip
            watcher.commissioning.add(r["id"])
            operator.take(r["id"])  # commissioning is automatic in both modes

        late = [c for c in cells if c.spec.commission_last]
        for c in cells:
            c.start()
            if not c.spec.commission_last:
                commission(c)
        say(f"dashboard: {server.url}/   login: {USERNAME} / {password}")
        for c in cells:
            say(f"  {c.spec.name}: {c.spec.story}")
        say("operator: " + ("virtual (--auto-operator)" if opts.auto_operator else
                            "you, in the dashboard (commissioning is automatic)"))  # fmt: skip
        deadline = None if opts.duration_s is None else t_start + opts.duration_s
        bumped = {c.spec.name: False for c in cells if "bump_mm" in c.spec.config}
        # the knock is scripted after commissioning (the baseline is the unbumped device), and
        # between jobs: a check whose readings straddle it would look like robot drift
        due: dict[str, tuple[float, int] | None] = dict.fromkeys(bumped)
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            if server.proc.poll() is not None:
                raise DemoError(f"the server exited: {server.tail()}")
            watcher.poll()
            first = [c.robot_id for c in cells if not c.spec.commission_last]
            if late and all(rid in watcher.commissioned for rid in first):
                for c in late:
                    commission(c)
                late = []
            for c in cells:
                name = c.spec.name
                if name not in bumped or bumped[name] or c.robot_id not in watcher.commissioned:
                    continue
                sim = getattr(c.vc, "sim", None)
                count = int(getattr(sim, "readings_measured", 0))
                when = due[name]
                if when is None:
                    due[name] = (c.vc.t_s + BUMP_AFTER_S, count)
                    at_h = (c.vc.t_s + BUMP_AFTER_S) / 3600
                    say(f"{name}: the device will be knocked after t={at_h:.2f} h (simulated)")
                elif c.vc.t_s >= when[0] and count == when[1]:  # no reading since the last poll
                    c.vc.physics.bump_at_s = c.vc.t_s
                    bumped[name] = True
                    say(f"{name}: the device is knocked at t={c.vc.t_s / 3600:.2f} h (simulated)")
                else:
                    due[name] = (when[0], count)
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
