"""``multical calibrate``, ``predict``, ``score`` and ``simulate-demo``: the identification
commands (imported by :mod:`multical.cli.main` only when one of them runs)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from multical.cli import render
from multical.cli.errors import UsageError
from multical.identify.calibrate import calibrate
from multical.identify.noise import NoiseModel
from multical.identify.result import RESULT_FORMAT, load_result
from multical.identify.tracker import TRACKER_RESULT_FORMAT
from multical.io.csvfiles import (
    read_joints_csv,
    read_validation_csv,
    write_positions_csv,
)
from multical.kinematics.mdh import fk_tcp
from multical.measurement.errors import InputError
from multical.measurement.session import FORMAT as SESSION_FORMAT
from multical.measurement.session import FORMATS as SESSION_FORMATS
from multical.measurement.session import MixedSession, load_measurements, load_session
from multical.measurement.tracker import TrackerSession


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


def _calibrate_tracker(args: argparse.Namespace, session: TrackerSession) -> int:
    from multical.identify.compliance import tracker_compliance
    from multical.identify.tracker import calibrate_tracker

    if args.identify_rod_sag:
        raise UsageError("tracker sessions have no rod: drop --identify-rod-sag")
    compliance = None
    if args.model != "geometric":
        kind = "lumped" if args.model == "lumped" else "preset"
        try:
            compliance = tracker_compliance(session.robot, kind)
        except InputError as exc:
            raise UsageError(f"--model {args.model}: {exc.reason}") from None
    result = calibrate_tracker(
        session,
        parameters=args.parameters,
        weighted=args.weighted,
        robust=args.robust,
        huber_k=args.huber_k,
        orientation_lever_mm=args.orientation_lever_mm,
        compliance=compliance,
    )
    if args.output:
        result.save(args.output)
    out = render.console()
    stats = result.residual_stats()
    n_pose = int(session.pose_mask.sum())
    kinds = f"tracker points: {session.n_readings}" + (f" ({n_pose} poses)" if n_pose else "")
    tool = "the target and the probe's orientation" if n_pose else "the target"
    comp = f", {len(result.compliance.names)} compliances" if result.compliance is not None else ""
    out.print(
        f"{kinds}; identified {result.rank} of {result.rank + len(result.left_out)} unknowns "
        f"({len(result.errors)} errors{comp}, {tool}, the instrument frame)"
    )
    out.print(f"identified: {', '.join(result.identified)}")
    for name, why in result.left_out.items():
        out.print(f"  held at nominal: {name} ({why})")
    t = result.target_frameN_mm
    out.print(f"target in frame N: ({t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}) mm")
    out.print(
        f"residual (instrument frame): mean {stats['mean_mm']:.4f} mm, rms "
        f"{stats['rms_mm']:.4f} mm, max {stats['max_mm']:.4f} mm"
    )
    if "rms_orientation_mrad" in stats:
        out.print(
            f"orientation residual: rms {stats['rms_orientation_mrad']:.4f} mrad, max "
            f"{stats['max_orientation_mrad']:.4f} mrad over {stats['n_poses']} poses"
        )
    if result.compliance is not None:
        out.print(f"masses: {result.compliance.mass_source}")
        for n, v in zip(result.compliance.names, result.compliance_c, strict=True):
            out.print(f"compliance {n}: {v:.4g} rad/(N m)")
    if result.robust is not None:
        rb = result.robust.to_dict()
        out.print(
            f"huber: threshold {rb['threshold']:.4g} (k {rb['k']:g} x scale {rb['scale']:.4g}); "
            f"{rb['n_downweighted']} points down-weighted, smallest weight {rb['min_weight']:.3f}"
        )
    for w in result.warnings:
        out.print(f"warning: {w}")
    if args.output:
        out.print(f"wrote {args.output}")
    return 0


def _calibrate_mixed(args: argparse.Namespace, session: MixedSession) -> int:
    """Device readings and tracker points together (multical.identify.mixed): always weighed,
    the device rows by the sensor noise flags, the tracker rows by the points' sigma_mm."""
    from multical.identify.mixed import calibrate_mixed

    if args.model != "geometric" or args.identify_rod_sag or args.robust != "none":
        raise UsageError(
            "mixed sessions (device readings and tracker points) take the geometric model, "
            "without --robust or --identify-rod-sag"
        )
    if args.parameters != "default":
        raise UsageError(
            "mixed sessions identify every error the structure allows: drop --parameters"
        )
    noise = NoiseModel(
        sensor_mm=args.sensor_sigma_mm,
        encoder_rad=float(np.deg2rad(args.encoder_sigma_deg)),
        datum_mm=args.datum_sigma_mm,
    )
    result = calibrate_mixed(session, noise=noise, orientation_lever_mm=args.orientation_lever_mm)
    if args.output:
        result.save(args.output)
    out = render.console()
    n_err = len(result.errors)
    out.print(
        f"device readings: {session.device.n_readings}, tracker points: "
        f"{session.tracker.n_readings}; identified {result.rank} of "
        f"{result.rank + len(result.left_out)} unknowns ({n_err} errors, the device frame, "
        "the target, the instrument frame)"
    )
    out.print(f"identified: {', '.join(result.identified)}")
    for name, why in result.left_out.items():
        out.print(f"  held at nominal: {name} ({why})")
    tracker_w = (
        "each point's sigma_mm"
        if result.tracker_sigma_mm is None
        else f"{result.tracker_sigma_mm:g} mm (the points carry no sigma_mm)"
    )
    out.print(f"weights: device {noise.sensor_mm:g} mm sensor sigma; tracker {tracker_w}")
    for part, st in result.residual_stats().items():
        frame = "base frame" if part == "device" else "instrument frame"
        out.print(
            f"{part} residual ({frame}): rms {st['rms_mm']:.4f} mm, max {st['max_mm']:.4f} mm "
            f"over {st['n_readings']} readings"
        )
    out.print(f"chi-square {result.chi_square:.4g} for {result.dof} degrees of freedom")
    for w in result.warnings:
        out.print(f"warning: {w}")
    if args.output:
        out.print(f"wrote {args.output}")
    return 0


def _ridge_choice(text: str) -> str | float:
    if text in ("cv", "none"):
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: give cv, none or a ridge in mm (e.g. 5)"
        ) from None
    if not (np.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: a ridge is a positive number of mm")
    return value


def _calibrate_constraints(args: argparse.Namespace) -> int:
    from multical.identify.constraint_selection import SETTINGS, select_setting
    from multical.identify.constraints import calibrate_constraints, mukca_spread_mm
    from multical.measurement.constraints import load_constraints

    if args.model != "geometric":
        raise UsageError("point-constraint sessions take the geometric model only")
    session = load_constraints(args.session)
    if args.placements:
        session = session.only([p.strip() for p in args.placements.split(",") if p.strip()])
    out = render.console()
    chosen: dict[str, Any]
    if args.ridge_mm == "cv":
        seeds = (0, 1, 2, 3, 4)
        with render.progress(transient=True) as bar:
            task = bar.add_task(
                f"{len(SETTINGS)} settings by joint-space cross-validation",
                total=len(SETTINGS) * len(seeds),
            )
            sel = select_setting(session, SETTINGS, seeds=seeds, on_score=lambda: bar.advance(task))
        chosen = dict(SETTINGS[sel.chosen])
        scores = ", ".join(f"{n} {v:.3f}" for n, v in sel.scores_mm.items())
        out.print(
            f"setting: {sel.chosen}, chosen by {sel.n_folds}-fold joint-space cross-validation "
            f"(mean held-out distance from the socket, mm: {scores})"
        )
    else:
        chosen = {} if args.ridge_mm == "none" else {"ridge_mm": float(args.ridge_mm)}
        if args.robust != "none":
            chosen["robust"] = args.robust
    result = calibrate_constraints(
        session, parameters=args.parameters or "all", huber_k=args.huber_k, **chosen
    )
    if args.output:
        Path(args.output).write_text(json.dumps(result.to_dict(), indent=1))
    n_known = len(result.identified)
    out.print(
        f"point constraints: {session.n_readings} readings at {len(session.placements)} "
        f"placements ({', '.join(session.placements)}); identified {n_known} unknowns"
    )
    out.print(f"identified: {', '.join(result.identified)}")
    for name, why in result.left_out.items():
        out.print(f"  held at nominal: {name} ({why})")
    for j, name in enumerate(session.placements):
        rows = session.placement_index == j
        spread = mukca_spread_mm(
            result.predict_base_mm(session.joints_rad[rows]), session.socket_index[rows]
        )
        out.print(f"{name}: ball spread about each socket (MUKCa's metric) {spread:.3f} mm")
    for w in result.warnings:
        out.print(f"warning: {w}")
    if args.output:
        out.print(f"wrote {args.output}")
    return 0


def _holds_constraints(path: str) -> bool:
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return False  # the loader below says what is wrong with it
    return isinstance(doc, dict) and "constraints" in doc and "measurements" not in doc


def cmd_calibrate(args: argparse.Namespace) -> int:
    if _holds_constraints(args.session):
        return _calibrate_constraints(args)
    if args.ridge_mm != "cv" or args.placements:
        raise UsageError("--ridge-mm and --placements apply to point-constraint sessions")
    args.parameters = args.parameters or "default"
    loaded = load_measurements(args.session)
    if isinstance(loaded, TrackerSession):
        return _calibrate_tracker(args, loaded)
    if isinstance(loaded, MixedSession):
        return _calibrate_mixed(args, loaded)
    if args.robust != "none":
        raise UsageError("--robust applies to tracker sessions (multical.session/2 tracker points)")
    if args.model == "lumped":
        raise UsageError(
            "--model lumped applies to tracker sessions; device sessions take --model compliant"
        )
    session = loaded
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
    if result.compliance is not None:
        render.console().print(f"masses: {result.compliance['mass_source']}")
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


def _score_tracker(args: argparse.Namespace) -> int:
    """A tracker result on a tracker session's points, in the instrument frame as identified
    (no re-registration)."""
    from multical.identify.tracker import tracker_predictor
    from multical.validation import AccuracyStats

    predict = tracker_predictor(json.loads(Path(args.model).read_text()), args.model)
    session = load_measurements(args.validation)
    if not isinstance(session, TrackerSession):
        raise UsageError(
            f"{args.validation}: a tracker result is scored on a tracker session "
            "(multical.session/2 with tracker points)"
        )
    d = np.linalg.norm(predict(session.joints_rad) - session.points_I_mm, axis=1)
    stats = AccuracyStats.from_errors(d)
    render.accuracy_table(
        {"calibrated": stats}, title="target position error, instrument frame (mm)"
    )
    if len(d) > 1:
        from scipy.stats import t

        half = float(t.ppf(0.975, len(d) - 1)) * float(d.std(ddof=1)) / np.sqrt(len(d))
        render.console().print(
            f"mean {d.mean():.3f} mm, 95 % interval [{d.mean() - half:.3f}, "
            f"{d.mean() + half:.3f}] (Student t, n = {len(d)})"
        )
    return 0


def cmd_score(args: argparse.Namespace) -> int:
    from multical.validation import accuracy

    fmt = _document_format(args.model)
    if fmt == TRACKER_RESULT_FORMAT:
        return _score_tracker(args)
    if fmt == RESULT_FORMAT:
        result = load_result(args.model)
        n_joints, label = result.robot.n_joints, "calibrated"
        predict = result.model_tcp_mm  # with compliance and sag when they were identified
    elif fmt in SESSION_FORMATS:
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
    c.add_argument("session", help="multical.session/1 or /2 JSON file")
    c.add_argument("-o", "--output", help="write the multical.result/1 JSON here")
    c.add_argument(
        "--parameters",
        default=None,
        choices=["default", "all"],
        help="error set: the minimal complete one (default) or all 5N for diagnosis; "
        "point-constraint sessions: every error the structure allows (all) unless given",
    )
    c.add_argument("--initial-frame", default="kabsch", choices=["kabsch", "eq4"])
    c.add_argument(
        "--model",
        default="geometric",
        choices=["geometric", "compliant", "lumped"],
        help="compliant: also identify joint 2/3 stiffness (docs/models.md); tracker sessions: "
        "joints 2-4 with the robot's preset masses; lumped (tracker sessions): one coefficient "
        "per joint and mass group",
    )
    c.add_argument("--identify-rod-sag", action="store_true", help="with --model compliant")
    c.add_argument(
        "--weighted",
        action="store_true",
        help="weight by the noise model below (tracker sessions: by each point's sigma_mm)",
    )
    c.add_argument(
        "--robust",
        default="none",
        choices=["none", "huber"],
        help="tracker sessions: Huber weights by IRLS (docs/models.md)",
    )
    c.add_argument("--huber-k", type=float, default=2.5, help="Huber threshold, robust sigmas")
    c.add_argument(
        "--orientation-lever-mm",
        type=float,
        default=100.0,
        help="tracker poses, unweighted: a rad of orientation residual weighs as this many mm",
    )
    c.add_argument(
        "--ridge-mm",
        type=_ridge_choice,
        default="cv",
        help="point-constraint sessions: the ridge toward nominal, mm; cv (default) chooses "
        "the setting by joint-space cross-validation on the session's own readings; none: "
        "the free fit",
    )
    c.add_argument(
        "--placements", help="point-constraint sessions: comma-separated placements to use"
    )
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
    sc.add_argument(
        "model",
        help="a result file, or a session file to score its nominal model; a tracker result "
        "is scored on a tracker session, in its instrument frame (no re-registration)",
    )
    sc.add_argument(
        "validation",
        help="CSV with j1_deg..jN_deg,x_mm,y_mm,z_mm, or a tracker session for a tracker result",
    )
    sc.set_defaults(func=cmd_score)

    # `multical demo` (the live demo plant) comes with the service (app/demo)
    d = sub.add_parser(
        "simulate-demo",
        help="simulate, calibrate and validate TX90 cells offline; print before/after",
    )
    d.add_argument("--seeds", type=int, default=20)
    d.add_argument("--per-position", type=int, default=8)
    d.set_defaults(func=cmd_demo)
