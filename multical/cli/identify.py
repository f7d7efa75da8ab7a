"""``multical calibrate``, ``predict``, ``score`` and ``simulate-demo``: the identification
commands (imported by :mod:`multical.cli.main` only when one of them runs)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from multical.cli import render
from multical.cli.errors import UsageError
from multical.identify.calibrate import calibrate
from multical.identify.noise import NoiseModel
from multical.identify.result import RESULT_FORMAT, load_result
from multical.io.csvfiles import (
    read_joints_csv,
    read_validation_csv,
    write_positions_csv,
)
from multical.kinematics.mdh import fk_tcp
from multical.measurement.session import FORMAT as SESSION_FORMAT
from multical.measurement.session import load_session


def _noise_from_args(args: argparse.Namespace) -> NoiseModel | None:
    if not args.weighted:
        return None
    try:
        return NoiseModel(
            sensor_mm=args.sensor_sigma_mm,
            encoder_rad=float(np.deg2rad(args.encoder_sigma_deg)),
            datum_mm=args.datum_sigma_mm,
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def cmd_calibrate(args: argparse.Namespace) -> int:
    session = load_session(args.session)
    result = calibrate(
        session,
        parameters=args.parameters,
        noise=_noise_from_args(args),
        initial_frame=args.initial_frame,
        model=args.model,
        identify_rod_sag=args.identify_rod_sag,
    )
    if args.output:
        result.save(args.output)
    render.calibration_summary(result, session, args.output)
    return 0


def cmd_predict(args: argparse.Namespace) -> int:
    result = load_result(args.result)
    joints = read_joints_csv(args.joints, result.robot.n_joints)
    xyz = result.predict(joints)
    write_positions_csv(args.output, xyz)
    render.console().print(f"wrote {len(xyz)} TCP positions (base frame, mm) to {args.output}")
    return 0


def _document_format(path: str) -> str | None:
    """The ``format`` field of a JSON file, or None; read errors surface in the loaders."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return doc.get("format") if isinstance(doc, dict) else None


def cmd_score(args: argparse.Namespace) -> int:
    from multical.validation import accuracy

    fmt = _document_format(args.model)
    if fmt == RESULT_FORMAT:
        result = load_result(args.model)
        n_joints, label = result.robot.n_joints, "calibrated"
        predict = result.model_tcp_mm  # with compliance and sag when they were identified
    elif fmt == SESSION_FORMAT:
        session = load_session(args.model)
        n_joints, label = session.robot.n_joints, "nominal"
        tcp_mdh = session.tcp_mdh

        def predict(q_rad: np.ndarray) -> np.ndarray:
            return fk_tcp(tcp_mdh, q_rad)
    else:
        raise UsageError(
            f"{args.model}: expected a {RESULT_FORMAT} result or a {SESSION_FORMAT} session file "
            "(readable JSON with that format field)"
        )
    q, measured = read_validation_csv(args.validation, n_joints)
    render.accuracy_table({label: accuracy(predict(np.deg2rad(q)), measured)})
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from multical.cli.demo import run_demo

    return run_demo(seeds=args.seeds, per_position=args.per_position)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    c = sub.add_parser("calibrate", help="identify MDH errors and the device pose from a session")
    c.add_argument("session", help="multical.session/1 JSON file")
    c.add_argument("-o", "--output", help="write the multical.result/1 JSON here")
    c.add_argument(
        "--parameters",
        default="default",
        choices=["default", "all"],
        help="error set: the minimal complete one (default) or all 5N for diagnosis",
    )
    c.add_argument("--initial-frame", default="kabsch", choices=["kabsch", "eq4"])
    c.add_argument(
        "--model",
        default="geometric",
        choices=["geometric", "compliant"],
        help="compliant: also identify joint 2/3 stiffness (docs/models.md)",
    )
    c.add_argument("--identify-rod-sag", action="store_true", help="with --model compliant")
    c.add_argument("--weighted", action="store_true", help="weight by the noise model below")
    c.add_argument("--sensor-sigma-mm", type=float, default=0.003)
    c.add_argument("--encoder-sigma-deg", type=float, default=0.0)
    c.add_argument("--datum-sigma-mm", type=float, default=0.0)
    c.set_defaults(func=cmd_calibrate)

    pr = sub.add_parser("predict", help="TCP positions for joint angles with a calibrated model")
    pr.add_argument("result", help="multical.result/1 JSON file")
    pr.add_argument("joints", help="CSV with header j1_deg,...,jN_deg")
    pr.add_argument("-o", "--output", required=True, help="CSV with x_mm,y_mm,z_mm (base frame)")
    pr.set_defaults(func=cmd_predict)

    sc = sub.add_parser("score", help="accuracy on a validation set (rigid registration)")
    sc.add_argument("model", help="a result file, or a session file to score its nominal model")
    sc.add_argument("validation", help="CSV with j1_deg..jN_deg,x_mm,y_mm,z_mm")
    sc.set_defaults(func=cmd_score)

    # `multical demo` (the live demo plant) comes with the service (app/demo)
    d = sub.add_parser(
        "simulate-demo",
        help="simulate, calibrate and validate TX90 cells offline; print before/after",
    )
    d.add_argument("--seeds", type=int, default=20)
    d.add_argument("--per-position", type=int, default=8)
    d.set_defaults(func=cmd_demo)
