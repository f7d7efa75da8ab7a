"""``multical export RESULT.json --format json|yaml|urdf -o FILE``."""

from __future__ import annotations

import argparse

from multical.cli import render
from multical.export.params import write_parameters
from multical.export.urdf import urdf_string, write_urdf
from multical.identify.result import load_result


def cmd_export(args: argparse.Namespace) -> int:
    result = load_result(args.result)
    if args.format == "urdf":
        text = urdf_string(
            result.robot.mdh,
            result.tcp_mdh,
            result.robot.joint_limits_rad,
            name=args.name or result.robot.model,
        )
        write_urdf(args.output, text)
    else:
        write_parameters(args.output, result, args.format)
    render.console().print(f"wrote the calibrated model ({args.format}) to {args.output}")
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    e = sub.add_parser("export", help="write a calibrated model as JSON, YAML or URDF")
    e.add_argument("result", help="multical.result/1 JSON file")
    e.add_argument("--format", required=True, choices=["json", "yaml", "urdf"])
    e.add_argument("-o", "--output", required=True, help="file to write")
    e.add_argument("--name", help="URDF robot name (default: the robot model)")
    e.set_defaults(func=cmd_export)
