"""``multical compensate RESULT.json TARGETS.csv -o JOINTS.csv`` and
``multical compensate RESULT.json --program PROG.mod -o PROG_COMP.mod`` (docs/compensation.md).

TARGETS.csv: ``x_mm,y_mm,z_mm`` (the ball centre in the calibrated base frame), optionally
``roll_deg,pitch_deg,yaw_deg`` (the TCP frame, ``Rz(yaw) Ry(pitch) Rx(roll)``; without them the
rod points down) and ``j1_deg..jN_deg`` (the program's joints: the IK branch nearest them is
taken). JOINTS.csv: per target the motor joints ``j1_deg..jN_deg`` for the calibrated model,
the corrected target ``corrected_x_mm..corrected_yaw_deg`` for a controller that keeps its
nominal model, the predicted residual ``residual_mm`` and ``reachable`` (0: no branch within
the joint limits; its numbers are empty).

RESULT.json is a ``multical.result/1`` or a tracker calibration ``multical.tracker-result/1``:
then the TCP is the identified tool (the target offset and, with poses, the probe's
orientation in MDH frame N; points: frame N's axes, so position-only targets point frame N's
z axis down), the base is MDH frame 0, the instrument frame takes no part, and the corrected
target is the nominal table's frame N at the joints carrying the same tool.

A program (RAPID ``.mod``, KRL ``.dat``, URScript ``.script``; or ``--format``) is written back
with every Cartesian target corrected for the controller's nominal model, every other byte as
it was; a target that cannot be compensated stops the command with its line and column.
``--joint-targets nominal`` compensates its joint targets too, read as the nominal model's
(computed offline); the default ``as-taught`` leaves them as they are. A target whose
compensated joints turn a joint more than ``--max-joint-change-deg`` (default 5) from the
program's own is refused: that happens near a singularity, not from a calibration.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
from rich.table import Table

from multical.cli import render
from multical.cli.errors import UsageError
from multical.compensation.programs import (
    EXTENSIONS,
    JOINT_MODES,
    MAX_JOINT_CHANGE_DEG,
    compensate_program,
)
from multical.compensation.programs.core import Format
from multical.compensation.targets import (
    Compensation,
    compensate,
    compensate_tracker,
    target_frames,
    tracker_tool_from_dict,
)
from multical.export.urdf import rpy_from_R
from multical.identify.mixed import MIXED_RESULT_FORMAT
from multical.identify.result import load_result
from multical.identify.tracker import TRACKER_RESULT_FORMAT
from multical.io.csvfiles import _columns, _numbers, _read, joint_columns
from multical.measurement.errors import InputError

POSITION = ["x_mm", "y_mm", "z_mm"]
ORIENTATION = ["roll_deg", "pitch_deg", "yaw_deg"]


def cmd_compensate(args: argparse.Namespace) -> int:
    if (args.targets is None) == (args.program is None):
        raise UsageError("give either TARGETS.csv or --program PROGRAM (one of them)")
    if _document(args.result).get("format") == MIXED_RESULT_FORMAT:
        raise UsageError(
            f"{args.result}: a mixed result ({MIXED_RESULT_FORMAT}) holds two tools (the rod's "
            "ball and the tracker target) in two frames, and compensation needs one: calibrate "
            "the device readings or the tracker points alone for a result to compensate with"
        )
    if args.program is not None:
        return _program(args)
    if args.format is not None or args.joint_targets is not None:
        raise UsageError("--format and --joint-targets apply to --program only")
    if args.max_joint_change_deg is not None:
        raise UsageError("--max-joint-change-deg applies to --program only")
    tracker = _tracker_document(args.result)
    if tracker is not None:
        tool = tracker_tool_from_dict(tracker, args.result)
        N = tool.robot.n_joints
    else:
        result = load_result(args.result)
        N = result.robot.n_joints
    header, rows = _read(args.targets)
    p = _numbers(args.targets, rows, _columns(args.targets, header, POSITION), POSITION)
    rpy = None
    if any(c in header for c in ORIENTATION):
        cols = _columns(args.targets, header, ORIENTATION)
        rpy = np.deg2rad(_numbers(args.targets, rows, cols, ORIENTATION))
    seed = None
    jc = joint_columns(N)
    if any(c in header for c in jc):
        seed = np.deg2rad(_numbers(args.targets, rows, _columns(args.targets, header, jc), jc))
    if N != 6:
        raise InputError("result", f"compensation needs a 6-joint robot; this one has {N}")
    frames = target_frames(p, rpy)
    out: Compensation = (
        compensate_tracker(tool, frames, seed)
        if tracker is not None
        else compensate(result, frames, seed)
    )
    corrected_cols = [f"corrected_{c}" for c in POSITION + ORIENTATION]
    with open(args.output, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([*jc, *corrected_cols, "residual_mm", "reachable"])
        for q, T, res, ok in zip(
            out.q_rad, out.corrected_T_base_tcp, out.residual_mm, out.reachable, strict=True
        ):
            if not ok:
                w.writerow([""] * (N + 7) + [0])
                continue
            cart = [*T[:3, 3], *np.rad2deg(rpy_from_R(T[:3, :3]))]
            w.writerow(
                [f"{v:.6f}" for v in np.rad2deg(q)] + [f"{v:.6f}" for v in cart] + [f"{res:.2e}", 1]
            )
    n_ok = int(out.reachable.sum())
    worst = float(np.nanmax(out.residual_mm)) if n_ok else float("nan")
    render.console().print(
        f"wrote joints for {n_ok} of {len(p)} targets to {args.output} "
        f"(predicted residual max {worst:.2e} mm)"
        + ("" if n_ok == len(p) else f"; {len(p) - n_ok} unreachable within the joint limits")
    )
    return 0


def _document(path: str) -> dict[str, Any]:
    """The parsed file, or {} when it is not a readable JSON object (load_result says why)."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def _tracker_document(path: str) -> dict[str, Any] | None:
    """The parsed file when it is a tracker result, else None (load_result reports the rest)."""
    doc = _document(path)
    return doc if doc.get("format") == TRACKER_RESULT_FORMAT else None


def _program(args: argparse.Namespace) -> int:
    fmt: Format | None = args.format or EXTENSIONS.get(Path(args.program).suffix.lower())
    if fmt is None:
        raise UsageError(
            f"--program {args.program}: cannot tell the format from its extension "
            f"({', '.join(sorted(EXTENSIONS))}); give --format rapid|krl|urscript"
        )
    if _tracker_document(args.result) is not None:
        raise UsageError(
            f"{args.result}: a tracker result ({TRACKER_RESULT_FORMAT}) compensates TARGETS.csv "
            "only; give the targets as CSV, or a multical.result/1 for --program"
        )
    result = load_result(args.result)
    with open(args.program, encoding="utf-8", newline="") as fh:
        text = fh.read()
    try:
        out = compensate_program(
            text,
            fmt,
            result,
            result.nominal,
            joint_targets=args.joint_targets or "as-taught",
            max_joint_change_deg=(
                MAX_JOINT_CHANGE_DEG
                if args.max_joint_change_deg is None
                else args.max_joint_change_deg
            ),
        )
    except InputError as exc:
        raise InputError(args.program, str(exc)) from None
    with open(args.output, "w", encoding="utf-8", newline="") as fh:
        fh.write(out.text)
    table = Table(title=f"{args.program} ({fmt}): {len(out.targets)} targets compensated")
    table.add_column("target")
    table.add_column("line", justify="right")
    table.add_column("residual_mm", justify="right")
    table.add_column("joint_change_deg", justify="right")
    for rec in out.targets:
        table.add_row(
            rec.name, str(rec.line), f"{rec.residual_mm:.2e}", f"{rec.joint_change_deg:.3f}"
        )
    con = render.console()
    con.print(table)
    con.print(
        f"wrote {args.output}: {len(out.targets)} targets, "
        f"predicted residual max {out.max_residual_mm:.2e} mm"
    )
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    c = sub.add_parser(
        "compensate",
        help="joints for Cartesian targets, or a RAPID/KRL/URScript program compensated",
    )
    c.add_argument("result", help="multical.result/1 or multical.tracker-result/1 JSON file")
    c.add_argument(
        "targets", nargs="?", help="CSV with x_mm,y_mm,z_mm [,roll_deg,pitch_deg,yaw_deg]"
    )
    c.add_argument(
        "--program", help="a controller program to compensate: RAPID .mod, KRL .dat, .script"
    )
    c.add_argument(
        "--format",
        choices=["rapid", "krl", "urscript"],
        help="the program's language (default: from its extension)",
    )
    c.add_argument(
        "--joint-targets",
        choices=JOINT_MODES,
        help="the program's joint targets: as-taught (default) leaves them as they are, "
        "nominal compensates them as joints computed with the nominal model (offline)",
    )
    c.add_argument(
        "--max-joint-change-deg",
        type=float,
        help="the largest change of a joint a compensated target may make (default "
        f"{MAX_JOINT_CHANGE_DEG:g} deg; more happens near a singularity: raise it only after "
        "checking the path)",
    )
    c.add_argument(
        "-o",
        "--output",
        required=True,
        help="CSV of joints and corrected targets, or the compensated program",
    )
    c.set_defaults(func=cmd_compensate)
