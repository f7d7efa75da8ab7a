"""``multical demo``: a live demo plant on the embedded default (registered by app.cli).

Only argparse here; the plant (:mod:`app.demo.plant`) is imported when the command runs."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    d = sub.add_parser(
        "demo",
        help="a live demo plant: the service, three virtual cells, checks, alarms, recalibrations",
        description=(
            "Start `multical serve` on SQLite in --data-dir, three virtual cells (slow drift, "
            "fast drift, a bumped device) with time accelerated, commission each with a "
            "recalibration, then let the monitoring loop run. Ends after --duration wall "
            "seconds or on Ctrl-C and prints a JSON summary on stdout (progress on stderr). "
            "The numerical-core demo without the service is `multical simulate-demo`."
        ),
    )
    d.add_argument("--port", type=int, default=8000, help="the service's port (default 8000)")
    d.add_argument(
        "--data-dir",
        type=Path,
        default=Path("data/demo"),
        help="the demo's data folder (default ./data/demo; a previous demo there is replaced)",
    )
    d.add_argument("--password", help="the `demo` admin's password (default: a random one)")
    d.add_argument(
        "--auto-operator",
        action="store_true",
        help="a virtual operator confirms mounts and approves every recalibration "
        "(without it only the commissioning is automatic; act in the dashboard)",
    )
    d.add_argument(
        "--duration", type=float, help="wall seconds to run once the cells start (default: Ctrl-C)"
    )
    d.add_argument(
        "--time-scale",
        type=float,
        help="simulated seconds per wall second between recalibrations (default 1200: a wall "
        "minute is 20 h; 7200 runs a simulated day of checks in a few wall minutes)",
    )
    d.add_argument(
        "--opcua",
        action="store_true",
        help="run the fast-drift cell through the OPC UA path: a PLC simulator (asyncua, Sign & "
        "Encrypt) and `multical gateway opcua`'s bridge (docs/integration-opcua.md)",
    )
    d.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    # lazy: `multical demo`'s plugin hook stays light for every other command
    from app.demo.plant import DemoOptions, run

    opts = DemoOptions(
        port=args.port,
        data_dir=args.data_dir,
        password=args.password,
        auto_operator=args.auto_operator,
        duration_s=args.duration,
        opcua=args.opcua,
    )
    if args.time_scale is not None:
        opts = dataclasses.replace(opts, time_scale=args.time_scale)
    return run(opts)
