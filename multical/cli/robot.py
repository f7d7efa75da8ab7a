"""``multical robot import|export|show``: robot description files (``multical.robot/1``).

multical robot import ROBOT.urdf [--base LINK] [--flange LINK] -o robot.json
multical robot import --dh TABLE.csv --convention standard|modified -o robot.json
multical robot export robot.json --format urdf -o robot.urdf
multical robot show PRESET|robot.json|ROBOT.urdf
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np

from multical.cli import render
from multical.cli.errors import UsageError
from multical.export.urdf import urdf_string, write_urdf
from multical.robots.dh import load_dh
from multical.robots.errors import RobotError
from multical.robots.files import load_robot, write_robot
from multical.robots.model import Robot
from multical.robots.presets import PRESETS
from multical.robots.urdf_import import load_urdf


def _robot(load: Callable[..., Robot], *args: object) -> Robot:
    """Run a robot loader; its RobotError (naming the joint, column or field) is bad input."""
    try:
        return load(*args)
    except RobotError as exc:
        raise UsageError(str(exc)) from None


def cmd_import(args: argparse.Namespace) -> int:
    if (args.urdf is None) == (args.dh is None):
        raise UsageError("robot import: give a URDF file or --dh TABLE.csv (one of them)")
    if args.dh is not None:
        if args.base or args.flange:
            raise UsageError("--base/--flange apply to a URDF, not to --dh")
        robot = _robot(load_dh, args.dh, args.convention)
    else:
        robot = _robot(load_urdf, args.urdf, args.base, args.flange)
    if args.name:
        robot = Robot(**{**robot.__dict__, "model": args.name})
    write_robot(args.output, robot)
    extra = [k for k in ("T_base_frame0", "T_frameN_flange") if getattr(robot, k) is not None]
    render.console().print(
        f"wrote {robot.model} ({robot.n_joints} joints"
        + (f"; fixed frames: {', '.join(extra)}" if extra else "")
        + f") to {args.output}"
    )
    return 0


def robot_urdf(robot: Robot) -> str:
    """URDF text of a robot (with its base and flange frames and joint speeds)."""
    speeds = robot.speed_limits_rad_s if robot.speed_limits_rad_s is not None else 10.0
    return urdf_string(
        robot.mdh,
        None,
        robot.joint_limits_rad,
        name=robot.model,
        velocity_rad_s=speeds,
        T_base_frame0=robot.T_base_frame0,
        T_frameN_flange=robot.T_frameN_flange,
    )


def cmd_export(args: argparse.Namespace) -> int:
    robot = _robot(load_robot, args.robot)
    write_urdf(args.output, robot_urdf(robot))
    render.console().print(f"wrote {robot.model} as URDF to {args.output}")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    robot = _robot(load_robot, args.robot)
    out = render.console()
    out.print(f"{robot.model}: {robot.source}")
    for i, row in enumerate(robot.mdh_rows()):
        lo, hi = np.rad2deg(robot.joint_limits_rad[i])
        out.print(
            f"  {i + 1}: theta {row['theta_deg']:9.3f}  d {row['d_mm']:9.3f}  "
            f"a {row['a_mm']:9.3f}  alpha {row['alpha_deg']:8.3f}  beta {row['beta_deg']:7.3f}"
            f"  limits [{lo:.1f}, {hi:.1f}] deg"
        )
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    r = sub.add_parser(
        "robot", help="robot description files: import a URDF or DH table, export URDF, show"
    )
    rs = r.add_subparsers(dest="robot_command", required=True)
    i = rs.add_parser("import", help="a URDF or a DH table -> multical.robot/1 JSON")
    i.add_argument("urdf", nargs="?", help="URDF file")
    i.add_argument("--base", help="URDF base link (default: the root link)")
    i.add_argument("--flange", help="URDF flange link (default: tool0, flange, or the tip)")
    i.add_argument("--dh", help="DH table CSV instead of a URDF (docs/formats.md)")
    i.add_argument("--convention", default="standard", choices=["standard", "modified"])
    i.add_argument("--name", help="robot name (default: the URDF's or the file's)")
    i.add_argument("-o", "--output", required=True, help="robot file to write")
    i.set_defaults(func=cmd_import)
    e = rs.add_parser("export", help="a robot file or preset -> URDF")
    e.add_argument("robot", help=f"robot file or preset ({', '.join(sorted(PRESETS))})")
    e.add_argument("--format", required=True, choices=["urdf"])
    e.add_argument("-o", "--output", required=True, help="URDF file to write")
    e.set_defaults(func=cmd_export)
    s = rs.add_parser("show", help="print a robot's MDH rows and limits")
    s.add_argument("robot", help="robot file, URDF or preset")
    s.set_defaults(func=cmd_show)
