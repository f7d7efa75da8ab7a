"""``multical gateway``: the OPC UA bridge between a cell's PLC and the service
(docs/integration-opcua.md)."""

from __future__ import annotations

import argparse
import asyncio
import signal
from pathlib import Path
from typing import Any

from multical.measurement.errors import InputError


def cmd_opcua(args: argparse.Namespace) -> int:
    from multical.cell.client import GatewayError
    from multical.cli.render import console
    from multical.gateway.bridge import Bridge
    from multical.gateway.config import load_config

    config = load_config(args.config)
    out = console()

    def log(line: str) -> None:  # one event, one line: never wrapped (a log file has no width)
        out.print(line, markup=False, soft_wrap=True)

    bridge = Bridge(config, log=log)
    log(f"OPC UA gateway: PLC {config.plc.endpoint} ({config.plc.security}) <-> {config.url}")
    if config.health_file is not None:
        log(f"health: {config.health_file} (multical gateway health --config {args.config})")

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await bridge.run(stop)

    try:
        asyncio.run(main())
    except GatewayError as exc:
        if exc.status in (401, 403):
            raise InputError("service.token", f"refused by the service: {exc.detail}") from None
        raise RuntimeError(str(exc)) from None
    c = bridge.counters
    log(
        f"stopped: {c.checks_run} checks, {c.calibration_jobs_run} calibration jobs, "
        f"{c.readings_posted} readings posted, {bridge.client.stats.retries} retries"
    )
    return 0


def cmd_health(args: argparse.Namespace) -> int:
    from multical.gateway.config import load_config
    from multical.gateway.health import health_lines, read_health

    config = load_config(args.config)
    path = config.health_file
    if path is None or not path.exists():
        raise InputError("bridge.health_file", f"{path} does not exist: is the bridge running?")
    try:
        doc = read_health(path)
    except ValueError as exc:
        raise InputError("bridge.health_file", str(exc)) from None
    print("\n".join(health_lines(doc)))
    return 0 if doc.get("ok") else 1


def cmd_plc_test(args: argparse.Namespace) -> int:
    from multical.cli.render import console
    from multical.gateway.config import load_config
    from multical.gateway.conformance import plc_test
    from multical.gateway.plc import PlcLink

    config = load_config(args.config)
    try:
        joints = [float(v) for v in args.joints_deg.split(",")]
    except ValueError:
        raise InputError(
            "--joints-deg", f"{args.joints_deg!r}: give degrees, comma-separated"
        ) from None
    if len(joints) != len(config.nodes.actual_position):
        raise InputError(
            "--joints-deg",
            f"{len(joints)} values; the robot has {len(config.nodes.actual_position)} axes",
        )
    out = console()

    def log(line: str) -> None:
        out.print(line, markup=False, soft_wrap=True)

    link = PlcLink(config.plc, config.nodes, config.timing, log)
    log(f"PLC conformance test: {config.plc.endpoint} ({config.plc.security}); the robot moves")
    report = asyncio.run(plc_test(link, joints, args.position))
    for line in report.lines(config.timing.handshake_timeout_s):
        log(line)
    return 0 if report.ok else 1


def cmd_make_cert(args: argparse.Namespace) -> int:
    from multical.gateway.security import make_certificate

    pair = make_certificate(
        args.folder,
        args.application_uri,
        args.common_name,
        hosts=tuple(args.host or ("localhost", "127.0.0.1")),
        days=args.days,
    )
    print(f"certificate {pair.certificate}\nprivate key {pair.private_key}")
    print("copy the certificate into the PLC's trusted certificates")
    return 0


def register(sub: Any) -> None:
    """Add ``gateway`` (``opcua``, ``health``, ``make-cert``) to the CLI's subparsers."""
    p = sub.add_parser("gateway", help="the OPC UA bridge between a cell's PLC and the service")
    gsub = p.add_subparsers(dest="gateway_command", required=True)
    o = gsub.add_parser(
        "opcua",
        help="run the gateway contract for a PLC on OPC UA",
        description="Run the gateway contract for a cell's PLC on OPC UA. The config file, the "
        "node map, the handshake the PLC program implements and the commissioning steps: "
        "docs/integration-opcua.md.",
    )
    o.add_argument("--config", required=True, type=Path, help="the cell's TOML config")
    o.set_defaults(func=cmd_opcua)
    h = gsub.add_parser(
        "health",
        help="print the running bridge's health file (exit 1 when not OK)",
        description="Print the health file of the bridge run with this config: the PLC "
        "session, its last refusal, the service, the waivers in force.",
    )
    h.add_argument("--config", required=True, type=Path, help="the cell's TOML config")
    h.set_defaults(func=cmd_health)
    t = gsub.add_parser(
        "plc-test",
        help="test a PLC program against the contract before commissioning (pass/fail per clause)",
        description="Play the bridge's side of the contract against the PLC of this config: the "
        "handshake, Done, withdrawal, the echo of the request taken up, a replaced request, the "
        "stop flag and JobActive; each clause PASS or FAIL with what was seen and the fix; exit "
        "1 on a failure. The robot moves to --joints-deg. docs/integration-opcua.md.",
    )
    t.add_argument("--config", required=True, type=Path, help="the cell's TOML config")
    t.add_argument(
        "--joints-deg",
        default="0,10,90,0,45,0",
        help="a safe pose the robot is moved to, deg, comma-separated (default 0,10,90,0,45,0)",
    )
    t.add_argument("--position", type=int, default=1, help="the fixture position sent")
    t.set_defaults(func=cmd_plc_test)
    c = gsub.add_parser("make-cert", help="make the bridge's client certificate and key")
    c.add_argument("folder", type=Path, help="where client.der and client.key.pem go")
    c.add_argument(
        "--application-uri",
        default="urn:multical:gateway",
        help="as plc.application_uri in the config",
    )
    c.add_argument("--common-name", default="MultiCal gateway")
    c.add_argument("--host", action="append", help="DNS name / address (repeatable)")
    c.add_argument("--days", type=int, default=730)
    c.set_defaults(func=cmd_make_cert)
