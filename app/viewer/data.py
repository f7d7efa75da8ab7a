"""What the 3D view shows, read from the database (read-only) into float32 arrays.

Frames: ``base`` (robot base) and ``W`` (device frame). Everything in :class:`SceneData` is in
the base frame, mm, except ``fixture_W_mm``; ``T_base_W`` maps W to base (from the active
parameter version's result, else a rigid fit of the session's measured points onto the
nominal TCPs, so a never-calibrated robot still shows something sensible). The measured error
map is :mod:`app.viewer.errors`'s, the model error map over the work volume
:mod:`app.viewer.workspace`'s, both on one colour scale (:mod:`app.viewer.colours`); the
default camera frames the fixture and the measured points (:func:`app.viewer.labels.frame`).
A stored compensated program picked for the view adds its targets
(:mod:`app.viewer.program_targets`), their corrections on the same colour scale. A tracker
session shown adds its points and residuals (:mod:`app.viewer.tracker_points`), on the same
colour scale too.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import exists, func, select
from sqlalchemy.orm import Session

from app.models import (
    CheckResult,
    Fixture,
    MeasurementSession,
    ParameterVersion,
    Reading,
    Recalibration,
    Robot,
)
from app.models.jobs import RECALIBRATION_FINAL
from app.programs import repository as programs
from app.robots.kinematics import library_robot
from app.sessions.service import CONSTRAINTS_SOURCE
from app.viewer import constraint_points, labels, program_targets, tracker_points, workspace
from app.viewer.colours import ColourScale
from app.viewer.errors import ErrorMap, check_map, validation_map
from multical.identify import load_result
from multical.kinematics.mdh import fk_tcp, mdh_from_rows
from multical.kinematics.transforms import apply_T, kabsch
from multical.measurement.errors import InputError
from multical.planning.ik import upright_home_rad
from multical.robots.rod import Rod

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Choice:
    id: int
    label: str


@dataclass(frozen=True)
class SceneData:
    """robot_id, session_id : what is shown; fixture_W_mm : (5, 3) datums in W, mm ((0, 3):
    the cell has no fixture and the session none of its own: none is drawn);
    home_position : 1-based position holding the device; T_base_W : (4, 4), mm;
    tcp_mdh : (N, 5) the drawn model (calibrated if there is an active version), mm/rad;
    joints_rad : (n, N) the session's configurations; measured/nominal/calibrated : (n, 3)
    TCPs in base, mm; errors : the error map; recalibration_id, next_position : the robot's
    recalibration in progress (or the one whose session is shown) and the 1-based fixture
    position it asks to mount next (None: none asked); model : the robot's model name; rod :
    the rod folded into tcp_mdh; capsule_radii_mm : its stored model's collision radii
    (upper arm, forearm, wrist, base; None: scaled from its links); home_rad : the pose drawn
    without a session (the arm upright); model_map : the active version's predicted error
    against the nominal model over the work volume (None: no active version); scale : the
    colour scale of both error maps; camera : the default camera (the fixture and the
    measured points framed); program : the compensated program shown (None: none picked);
    program_problem : why a picked program is not drawn (its texts cannot be read); tracker :
    the tracker session's points and residuals (None: not a tracker session); tracker_problem
    : why a tracker session's points are not drawn."""

    robot_id: int
    session_id: int | None
    calibrated: bool
    fixture_W_mm: F32
    home_position: int
    T_base_W: F64
    tcp_mdh: F64
    joints_rad: F64
    measured_mm: F32
    nominal_mm: F32
    calibrated_mm: F32
    errors: ErrorMap
    recalibration_id: int | None
    next_position: int | None
    model: str = "staubli_tx90"
    rod: Rod = field(default_factory=lambda: Rod(125.0, 500.0, 90.0))
    capsule_radii_mm: tuple[float, float, float, float] | None = None
    home_rad: F64 | None = None
    model_map: workspace.ModelErrorMap | None = None
    scale: ColourScale = field(default_factory=lambda: ColourScale(1.0, (0.0, 1.0), 0.3, 0.5))
    camera: labels.Camera = labels.DEFAULT_CAMERA
    program: program_targets.ProgramTargets | None = None
    program_problem: str | None = None
    tracker: tracker_points.TrackerPoints | None = None
    tracker_problem: str | None = None


def robot_choices(db: Session) -> list[Choice]:
    return [Choice(r.id, f"{r.id}: {r.name}") for r in db.scalars(select(Robot).order_by(Robot.id))]


def _utc(t: dt.datetime) -> dt.datetime:
    return t.astimezone(dt.UTC) if t.tzinfo is not None else t.replace(tzinfo=dt.UTC)


def session_choices(db: Session, robot_id: int) -> list[Choice]:
    """The robot's last 200 sessions, grouped: calibrations first (newest first), then the
    checks by UTC day (newest day first), then any other kind; every time with its zone (the
    viewer process knows no browser's zone: UTC, said so)."""
    rows = list(
        db.scalars(
            select(MeasurementSession)
            .where(MeasurementSession.robot_id == robot_id)
            .order_by(MeasurementSession.id.desc())
            .limit(200)
        )
    )
    order = {"calibration": 0, "check": 1}
    rows.sort(key=lambda s: (order.get(s.kind, 2), -_utc(s.created_at).timestamp(), -s.id))
    out = []
    for s in rows:
        at = _utc(s.created_at)
        if s.kind == "calibration":
            label = f"calibration · session {s.id} · {at:%Y-%m-%d %H:%M} UTC"
        elif s.kind == "check":
            label = f"checks of {at:%Y-%m-%d} (UTC) · session {s.id} · {at:%H:%M} UTC"
        else:
            label = f"{s.kind} · session {s.id} · {at:%Y-%m-%d %H:%M} UTC"
        out.append(Choice(s.id, label))
    return out


def program_choices(db: Session, robot_id: int) -> list[Choice]:
    """The robot's newest compensated programs, "7: seam.mod (rapid, v2)"."""
    return [
        Choice(pid, f"{pid}: {name} ({kind}, v{version})")
        for pid, name, kind, version in programs.choices(db, robot_id)
    ]


def default_session(db: Session, robot_id: int) -> int | None:
    """The robot's newest session that has readings (None: none has)."""
    has_readings = exists(select(Reading.id).where(Reading.session_id == MeasurementSession.id))
    found = db.scalar(
        select(MeasurementSession.id)
        .where(MeasurementSession.robot_id == robot_id, has_readings)
        .order_by(MeasurementSession.id.desc())
        .limit(1)
    )
    return int(found) if found is not None else None


def recalibration_for(db: Session, robot_id: int, session_id: int | None) -> Recalibration | None:
    """The recalibration whose session is shown, else the robot's newest one in progress."""
    if session_id is not None:
        shown = db.scalar(select(Recalibration).where(Recalibration.session_id == session_id))
        if shown is not None and shown.robot_id == robot_id:
            return shown
    return db.scalar(
        select(Recalibration)
        .where(Recalibration.robot_id == robot_id, Recalibration.state.not_in(RECALIBRATION_FINAL))
        .order_by(Recalibration.id.desc())
        .limit(1)
    )


def next_position(recal: Recalibration | None) -> int | None:
    """The position a recalibration waits to have mounted or is measuring (1-based)."""
    if recal is None or recal.state not in ("awaiting_mount", "measuring"):
        return None
    if recal.step >= len(recal.position_order):
        return None
    return int(recal.position_order[recal.step])


def stamp(
    db: Session, robot_id: int, session_id: int | None, program_id: int | None = None
) -> tuple[object, ...]:
    """Changes whenever what :func:`load` would draw may have changed: new readings, a new
    active version, a new check, a recalibration's step, the program recompensated."""
    readings = db.execute(
        select(func.count(Reading.id), func.max(Reading.id)).where(Reading.session_id == session_id)
    ).one()
    active = db.scalar(
        select(ParameterVersion.id).where(
            ParameterVersion.robot_id == robot_id, ParameterVersion.status == "active"
        )
    )
    check = db.scalar(select(func.max(CheckResult.id)).where(CheckResult.robot_id == robot_id))
    recal = recalibration_for(db, robot_id, session_id)
    recal_state = (recal.id, recal.state, recal.step) if recal is not None else None
    shown = programs.stamp(db, program_id) if program_id is not None else None
    return (tuple(readings), active, check, recal_state, default_session(db, robot_id), shown)


def _readings(db: Session, session_ids: list[int], limit: int | None = None) -> list[Reading]:
    if not session_ids:
        return []
    stmt = select(Reading).where(Reading.session_id.in_(session_ids)).order_by(Reading.id.desc())
    if limit is not None:
        stmt = stmt.limit(limit)
    return list(db.scalars(stmt))


def _arrays(readings: list[Reading]) -> tuple[F64, F64, NDArray[np.int64]]:
    """(joints_rad (n, N), displacement_mm (n, 3), position index 0-based (n,))."""
    if not readings:
        return np.zeros((0, 6)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    q = np.deg2rad(np.array([r.joints_deg for r in readings], dtype=float))
    d = np.array([r.displacement_mm for r in readings], dtype=float)
    j = np.array([r.position - 1 for r in readings], dtype=np.int64)
    return q, d, j


def _program(
    db: Session, robot_id: int, program_id: int | None
) -> tuple[program_targets.ProgramTargets | None, str | None]:
    if program_id is None:
        return None, None
    try:
        return program_targets.load(db, robot_id, program_id), None
    except InputError as exc:
        return None, f"program {program_id} cannot be read: {exc}"


def _tracker(
    db: Session, robot: Robot, ms: MeasurementSession | None
) -> tuple[tracker_points.TrackerPoints | None, str | None]:
    if ms is None:
        return None, None
    constraints = ms.source == CONSTRAINTS_SOURCE
    try:
        if constraints:
            return constraint_points.load(db, robot, ms), None
        return tracker_points.load(db, robot, ms), None
    except InputError as exc:
        what = "point-constraint" if constraints else "tracker"
        return None, f"{what} session {ms.id} cannot be drawn: {exc}"


def load(
    db: Session, robot_id: int, session_id: int | None, program_id: int | None = None
) -> SceneData:
    """The scene for a robot and one of its sessions (None: no session; fixture and robot),
    with one of its compensated programs' targets (None: none)."""
    robot = db.get(Robot, robot_id)
    if robot is None:
        raise LookupError(f"robot {robot_id}")
    fixture = db.scalar(select(Fixture).where(Fixture.cell_id == robot.cell_id, Fixture.is_current))
    ms = db.get(MeasurementSession, session_id) if session_id is not None else None
    if ms is not None and ms.robot_id != robot_id:
        ms = None
    setup = ms.setup if ms is not None else {}
    # the session's own fixture, else the cell's current one; none recorded: nothing drawn
    positions = (setup.get("fixture") or {}).get("positions_mm") or (
        fixture.positions_mm if fixture else []
    )
    fixture_W = np.asarray(positions, dtype=float).reshape(-1, 3)
    home = int(
        (setup.get("fixture") or {}).get("home_position")
        or (fixture.home_position if fixture else 1)
    )
    rod_doc = setup.get("rod") or {"l1_mm": 125.0, "l2_mm": 500.0, "gamma_deg": 90.0}
    rod = Rod(float(rod_doc["l1_mm"]), float(rod_doc["l2_mm"]), float(rod_doc["gamma_deg"]))
    nominal_rows = (setup.get("robot") or {}).get("mdh") or robot.nominal_mdh
    nominal_mdh = rod.tcp_mdh(mdh_from_rows(nominal_rows))

    active = db.scalar(
        select(ParameterVersion).where(
            ParameterVersion.robot_id == robot_id, ParameterVersion.status == "active"
        )
    )
    result = load_result(active.result) if active is not None else None

    readings = list(reversed(_readings(db, [ms.id]))) if ms is not None else []
    q, d, j = _arrays(readings)
    if not len(fixture_W):  # no datum to add the displacements to: no measured points
        d, j = np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    p_W = fixture_W[np.clip(j, 0, len(fixture_W) - 1)] + d if len(j) else np.zeros((0, 3))
    nominal_tcp = fk_tcp(nominal_mdh, q) if len(q) else np.zeros((0, 3))
    if result is not None:
        T_base_W = np.asarray(result.T_base_W, dtype=float)
        calibrated_tcp = result.model_tcp_mm(q) if len(q) else np.zeros((0, 3))
        drawn_mdh = result.tcp_mdh
    else:
        T_base_W = kabsch(p_W, nominal_tcp) if len(p_W) >= 3 else np.eye(4)
        calibrated_tcp = nominal_tcp
        drawn_mdh = nominal_mdh
    measured = apply_T(T_base_W, p_W) if len(p_W) else np.zeros((0, 3))

    # the job page shows its recalibration's session: its validation; else the robot's drift
    recal = recalibration_for(db, robot_id, ms.id if ms is not None else None)
    shown = recal is not None and ms is not None and recal.session_id == ms.id
    errors = validation_map(db, robot, recal, fixture_W) if shown and recal is not None else None
    if errors is None:
        errors = check_map(db, robot, T_base_W, fixture_W)
    fixture_base = apply_T(T_base_W, fixture_W) if len(fixture_W) else np.zeros((0, 3))
    model_map = None
    if active is not None and result is not None:
        toward = fixture_base.mean(0) if len(fixture_base) else np.array([1.0, 0.0, 0.0])
        azimuth = float(np.arctan2(toward[1], toward[0]))
        model_map = workspace.cached_map(result, active.id, active.version, azimuth)
    shown_mm = [float(errors.error_mm.max())] if len(errors.error_mm) else []
    if model_map is not None:
        shown_mm.append(model_map.max_mm)
    program, program_problem = _program(db, robot_id, program_id)
    if program is not None and program.points.max_correction_mm is not None:
        shown_mm.append(program.points.max_correction_mm)
    tracker, tracker_problem = _tracker(db, robot, ms)
    if tracker is not None and tracker.max_mm is not None:
        shown_mm.append(tracker.max_mm)
    scale = ColourScale.covering(shown_mm, robot.warning_level_mm, robot.alarm_level_mm)
    home_rad = _home(np.asarray(drawn_mdh, dtype=float))
    framed = np.vstack([fixture_base, measured]) if len(fixture_base) else measured
    if tracker is not None:  # its points in view
        framed = np.vstack([framed, tracker.anchor_base_mm, tracker.measured_base_mm])
    if not len(framed):  # nothing measured: the robot's base and its ball, upright
        q_home = home_rad if home_rad is not None else np.zeros(len(drawn_mdh))
        framed = np.vstack([np.zeros(3), fk_tcp(np.asarray(drawn_mdh, float), q_home[None])])
    if program is not None and len(program.points.nominal_base_mm):  # its targets in view too
        framed = np.vstack([framed, program.points.nominal_base_mm])
    return SceneData(
        robot_id=robot_id,
        session_id=ms.id if ms is not None else None,
        calibrated=result is not None,
        fixture_W_mm=fixture_W.astype(np.float32),
        home_position=home,
        T_base_W=T_base_W,
        tcp_mdh=np.asarray(drawn_mdh, dtype=float),
        joints_rad=q,
        measured_mm=np.asarray(measured, dtype=np.float32).reshape(-1, 3),
        nominal_mm=np.asarray(nominal_tcp, dtype=np.float32).reshape(-1, 3),
        calibrated_mm=np.asarray(calibrated_tcp, dtype=np.float32).reshape(-1, 3),
        errors=errors,
        recalibration_id=recal.id if recal is not None else None,
        next_position=next_position(recal),
        model=robot.model,
        rod=rod,
        capsule_radii_mm=library_robot(robot).capsule_radii_mm,
        home_rad=home_rad,
        model_map=model_map,
        scale=scale,
        camera=labels.frame(np.asarray(framed, dtype=float).reshape(-1, 3) * 1e-3),
        program=program,
        program_problem=program_problem,
        tracker=tracker,
        tracker_problem=tracker_problem,
    )


def _home(tcp_mdh: F64) -> F64 | None:
    """The arm-upright pose of a 6R arm (None: not one; the viewer draws zeros)."""
    try:
        return upright_home_rad(tcp_mdh) if len(tcp_mdh) == 6 else None
    except ValueError:
        return None
