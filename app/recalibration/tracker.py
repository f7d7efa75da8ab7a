"""Tracker sessions through the approval gate. Never commits.

An uploaded ``multical.session/2`` document with tracker points or poses (a laser tracker's
reflector, a 6-DoF probe; :mod:`multical.measurement.tracker`) yields a candidate parameter
version that is validated, judged and approved as a five-position recalibration's:

    upload (POST /api/v1/robots/{robot_id}/tracker-sessions) ──> solving
      ──(solve task: identification on the kept readings, the held-out readings scored,
         the verdict recorded)──> awaiting_approval ──(operator: approve, through the
         approval gate)──> active (-> superseded)   (or rejected / failed / cancelled)

The row is a ``recalibrations`` row with ``plan["format"] == TRACKER_FORMAT`` (as the
adaptive policy marks its own), so the recovery sweep, the approval, the rejection, the
audit and the job page are the recalibration's.

**The split.** Reading i (0-based, in the document's order) is held out when
``i % HOLD_OUT_EVERY == HOLD_OUT_EVERY - 1``: every 4th reading (the 4th, 8th, ...); the
others identify. Every 4th rather than a random draw: the same document always gives the
same split, and a session measured along a path is held out along all of it.

**The validation** is the held-out readings, scored without re-registration: ``after``, the
candidate's predicted target (its identified instrument frame and target) against each
measured point, mm (the norm, in the instrument frame); ``before``, the robot's active
version (else its nominal model) with only the instrument frame and the target fitted on the
same kept readings, scored on the same held-out ones. The approval gate judges
``after_max_mm`` against the robot's warning level as it judges a validation check, and the
verdict is recorded with those levels and numbers.

**The candidate** is a ``multical.result/1`` document (what every consumer of a version
reads): the identified flange table, the cell's current rod, and the device frame
``T_base_W`` carried over from the active version (else the fixture's installed pose): a
tracker does not see the MultiCal device. The tracker identification itself
(``multical.tracker-result/1``, with its standard errors) is kept in it as ``tracker_result``;
the result/1 block lists the identified errors without standard errors (the tracker
identification's correlations are not carried over), so it makes no accuracy prediction.
On approval the version gets a check set whose first check is its baseline (there is no
validation check at the device to take it from).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from app.errors import ProblemError
from app.models import MeasurementSession, Recalibration, Robot, User
from app.models.jobs import RecalibrationState
from app.queue import Queue, after_commit
from app.recalibration import repository
from app.recalibration.schemas import RecalibrationOut
from app.recalibration.service import SOLVE_TASK, TRACKER_FORMAT, describe, fail
from app.robots import gate, kinematics
from app.robots import service as robots
from app.robots.schemas import ParameterVersionCreate
from app.schemas import require_finite
from app.sessions.service import TRACKER_SOURCE, tracker_document
from multical.identify.identifiability import Identifiability
from multical.identify.parameters import POSE_NAMES
from multical.identify.result import CalibrationResult
from multical.identify.tracker import TrackerResult, calibrate_tracker
from multical.measurement.errors import InputError
from multical.measurement.tracker import FORMAT_V2, TrackerSession, parse_tracker
from multical.observability.indices import observability_from_singular_values
from multical.robots.model import Robot as LibraryRobot
from multical.robots.rod import Rod as LibraryRod

S = RecalibrationState
HOLD_OUT_EVERY = 4
"""Every 4th reading is held out for the validation (module doc)."""


def held_out(n: int) -> tuple[list[int], list[int]]:
    """(kept, held out) reading indices of a session of ``n`` readings (module doc)."""
    out = [i for i in range(n) if i % HOLD_OUT_EVERY == HOLD_OUT_EVERY - 1]
    return [i for i in range(n) if i % HOLD_OUT_EVERY != HOLD_OUT_EVERY - 1], out


def _problem(exc: InputError, where: str = "body") -> ProblemError:
    return ProblemError(422, exc.reason, field=f"{where}.{exc.field}" if exc.field else where)


def parse(doc: dict[str, Any], robot: LibraryRobot, model: str) -> TrackerSession:
    """The library's validation of a tracker session for a robot of ``model`` (its own
    nominal flange table, not the document's), with enough readings kept after the
    split; a ProblemError 422 naming the field otherwise."""
    require_finite(doc, "body")
    if doc.get("format") != FORMAT_V2:
        raise ProblemError(
            422,
            f"is {doc.get('format')!r}; a tracker session is a {FORMAT_V2!r} document with a "
            "'tracker' section (multical import writes one)",
            field="body.format",
        )
    if "constraints" in doc and "tracker" not in doc:
        raise ProblemError(
            422,
            "a point-constraint session is not identified by the service yet; calibrate it "
            "with `multical calibrate` and upload the result as a parameter version",
            field="body.constraints",
        )
    if "tracker" in doc and "measurements" in doc:
        raise ProblemError(
            422,
            "device readings beside the tracker points would be dropped: the service "
            "identifies tracker points alone; upload the device readings with POST "
            "/api/v1/sessions, or identify the mixed session with `multical calibrate`",
            field="body.measurements",
        )
    if "tracker" not in doc:
        what = "device readings" if "measurements" in doc else "nothing to identify"
        raise ProblemError(
            422,
            f"is missing ({what}); give the tracker points (device readings are uploaded with "
            "POST /api/v1/sessions)",
            field="body.tracker",
        )
    given = (doc.get("robot") or {}).get("model") if isinstance(doc.get("robot"), dict) else None
    if given is not None and given != model:
        raise ProblemError(
            422,
            f"is {given!r}; the robot is a {model!r}: upload the session for the robot it "
            "was measured on",
            field="body.robot.model",
        )
    try:
        session = parse_tracker(doc, robot)
    except InputError as exc:
        raise _problem(exc) from None
    points = doc["tracker"]["points"]
    kept, _ = held_out(len(points))
    try:  # the same checks, now only the count can fail
        parse_tracker({**doc, "tracker": {**doc["tracker"], "points": [points[i] for i in kept]}},
                      robot)  # fmt: skip
    except InputError as exc:
        raise ProblemError(
            422,
            f"{exc.reason} — after every {HOLD_OUT_EVERY}th point is held out for the "
            f"validation, {len(kept)} of {len(points)} identify",
            field="body.tracker.points",
        ) from None
    return session


def upload(
    db: Session, queue: Queue | None, robot: Robot, doc: dict[str, Any], note: str, actor: User
) -> Recalibration:
    """Store the session (validated) and the recalibration that identifies it on the task
    queue. 409 while another recalibration of the robot is open, or when the cell has no
    current rod or fixture or the device frame is unknown (the candidate needs them)."""
    running = repository.open_for_robot(db, robot.id)
    if running is not None:
        raise ProblemError(
            409,
            f"recalibration {running.id} of this robot is {running.state}; finish or cancel "
            "it first",
            field="path.robot_id",
        )
    session = parse(doc, kinematics.library_robot(robot), robot.model)
    cell = robots.get_cell(db, robot.cell_id, "path.robot_id")
    rod, fixture = robots.current_rod(db, cell.id), robots.current_fixture(db, cell.id)
    if rod is None or fixture is None:
        raise ProblemError(
            409, "the cell needs a current rod and fixture (the candidate's checks run on the "
            "device)", field="path.robot_id",
        )  # fmt: skip
    active = robots.active_version(db, robot.id)
    kinematics.best_T_base_W(fixture, active)  # 409 if the device frame is unknown
    setup = {
        "robot": {"model": robot.model, "mdh": robot.nominal_mdh,
                  "joint_limits_deg": robot.joint_limits_deg},
        "tracker": doc["tracker"],
    }  # fmt: skip
    if active is not None:
        setup["parameter_version_id"] = active.id
    ms = MeasurementSession(
        cell_id=cell.id,
        robot_id=robot.id,
        rod_id=rod.id,
        fixture_id=fixture.id,
        kind="calibration",
        source=TRACKER_SOURCE,
        setup=setup,
        note=note,
        created_by_id=actor.id,
    )
    db.add(ms)
    db.flush()
    kept, out = held_out(session.n_readings)
    recal = Recalibration(
        cell_id=cell.id,
        robot_id=robot.id,
        state=S.SOLVING,
        plan={
            "format": TRACKER_FORMAT,
            "hold_out_every": HOLD_OUT_EVERY,
            "n_readings": session.n_readings,
            "n_identify": len(kept),
            "n_held_out": len(out),
            "poses": session.has_poses,
            "instrument": session.instrument,
        },
        n_configurations=session.n_readings,
        session_id=ms.id,
        previous_version_id=active.id if active else None,
        created_by_id=actor.id,
    )
    db.add(recal)
    db.flush()
    after_commit(db, queue, SOLVE_TASK, recal.id)
    return recal


# -- the task -------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackerInputs:
    recal_id: int
    attempt: int
    session: TrackerSession  # the robot's nominal flange model
    before_mdh: np.ndarray  # (N, 5) the active version's flange table (else nominal), mm/rad
    rod: LibraryRod
    T_base_W: np.ndarray  # (4, 4) carried over: the active version's, else the fixture's


@dataclass(frozen=True)
class TrackerSolved:
    result: dict[str, Any]  # multical.result/1, with tracker_result
    validation: dict[str, Any]


@dataclass(frozen=True)
class TrackerFailed:
    reason: str


def inputs(db: Session, recal: Recalibration) -> TrackerInputs | None:
    ms = db.get(MeasurementSession, recal.session_id) if recal.session_id else None
    robot = robots.get_robot(db, recal.robot_id)
    rod = robots.current_rod(db, robot.cell_id)
    fixture = robots.current_fixture(db, robot.cell_id)
    previous = (
        robots.get_version(db, recal.previous_version_id) if recal.previous_version_id else None
    )
    try:
        if ms is None or rod is None or fixture is None:
            raise ValueError("the session, the cell's rod or its fixture is gone")
        lib = kinematics.library_robot(robot)
        session = parse_tracker(tracker_document(ms), lib)
        before = kinematics.library_robot(robot, previous.mdh if previous else None).mdh
        T = kinematics.best_T_base_W(fixture, previous)
    except (ValueError, ProblemError) as exc:
        fail(db, recal, S.SOLVING, f"cannot identify: {getattr(exc, 'detail', exc)}")
        return None
    return TrackerInputs(
        recal.id,
        recal.attempt,
        session,
        np.asarray(before),
        kinematics.library_rod(rod),
        np.asarray(T),
    )


def _errors_mm(predicted_I_mm: np.ndarray, measured_I_mm: np.ndarray) -> np.ndarray:
    return np.asarray(np.linalg.norm(predicted_I_mm - measured_I_mm, axis=1))


def _stats(prefix: str, errors: np.ndarray) -> dict[str, Any]:
    return {
        f"{prefix}_rms_mm": float(np.sqrt(np.mean(errors**2))),
        f"{prefix}_mean_mm": float(errors.mean()),
        f"{prefix}_max_mm": float(errors.max()),
        f"errors_{prefix}_mm": errors.round(6).tolist(),
    }


def as_result(tres: TrackerResult, rod: LibraryRod, T_base_W: np.ndarray, n: int) -> dict[str, Any]:
    """The tracker identification as the multical.result/1 a version carries (module doc)."""
    names = [m for m in tres.identified if m in tres.errors] + list(POSE_NAMES)
    k = len(names) - 6
    ident: Identifiability = tres.identifiability
    sv = np.asarray(ident.singular_values, float)
    res = CalibrationResult(
        robot=tres.robot,
        nominal=tres.nominal,
        rod=rod,
        T_base_W=np.asarray(T_base_W, float),
        names=names,
        x=np.array([tres.errors[m] for m in names[:k]] + [0.0] * 6),
        std_errors=np.full(len(names), np.nan),
        correlation=np.eye(len(names)),
        residual_mm=tres.residual_I_mm,
        observability=observability_from_singular_values(sv[sv > 0] if (sv > 0).any() else sv, n),
        rank=tres.rank,
        sigma_mm=float("nan"),
        success=tres.success,
        message=tres.message,
        iterations=tres.iterations,
        cost=float(0.5 * np.sum(tres.residual_I_mm**2)),
        warnings=[
            *tres.warnings,
            "identified from tracker points: T_base_W (the MultiCal device frame) is carried "
            "over from the active version, not identified; the standard errors are in "
            "tracker_result",
        ],
        options={"source": "tracker", "hold_out_every": HOLD_OUT_EVERY},
    )
    doc = res.to_dict()
    doc["tracker_result"] = tres.to_dict()
    return doc


def solve(inputs: TrackerInputs) -> TrackerSolved | TrackerFailed:
    """Identify on the kept readings; score the candidate and the version before it on the
    held-out ones (module doc). Pure: no session."""
    s = inputs.session
    kept, out = held_out(s.n_readings)
    train, test = s.subset(kept), s.subset(out)
    try:
        tres = calibrate_tracker(train)
        base = replace(train, robot=replace(train.robot, mdh=inputs.before_mdh))
        before = calibrate_tracker(base, parameters=[])
        doc = as_result(tres, inputs.rod, inputs.T_base_W, len(kept))
    except (InputError, ValueError, np.linalg.LinAlgError) as exc:
        return TrackerFailed(f"identification failed: {exc}")
    if not (tres.success and math.isfinite(float(np.sum(tres.residual_I_mm)))):
        return TrackerFailed(f"identification failed: {tres.message}")
    after_e = _errors_mm(tres.predict_I_mm(test.joints_rad), test.points_I_mm)
    before_e = _errors_mm(before.predict_I_mm(test.joints_rad), test.points_I_mm)
    fit = tres.residual_stats()
    validation = {
        "method": f"held-out tracker points: every {HOLD_OUT_EVERY}th reading of the session "
        "(not used by the identification), scored in the instrument frame without "
        "re-registration",
        "held_out_readings": out,
        "n_readings": len(kept),
        "n_held_out": len(out),
        "residual_rms_mm": fit["rms_mm"],
        "residual_mean_mm": fit["mean_mm"],
        "residual_max_mm": fit["max_mm"],
        "targets_deg": np.rad2deg(test.joints_rad).round(6).tolist(),
        **_stats("after", after_e),
        **_stats("before", before_e),
    }
    return TrackerSolved(doc, validation)


def store(db: Session, inputs: TrackerInputs, outcome: TrackerSolved | TrackerFailed) -> None:
    """The candidate version and its recorded verdict; then ``awaiting_approval``."""
    recal = repository.find(db, inputs.recal_id, for_update=True)  # as compute.store_solution
    if recal is None or recal.attempt != inputs.attempt or recal.state != S.SOLVING:
        return
    if isinstance(outcome, TrackerFailed):
        fail(db, recal, S.SOLVING, outcome.reason)
        return
    robot = robots.get_robot(db, recal.robot_id)
    try:
        version = robots.create_parameter_version(
            db,
            robot,
            ParameterVersionCreate(
                result=outcome.result,
                session_id=recal.session_id,
                note=f"tracker session {recal.session_id}",
            ),
            recal.created_by_id,
        )
    except ProblemError as exc:
        fail(db, recal, S.SOLVING, f"the candidate is not a valid version: {exc.detail}")
        return
    v = dict(outcome.validation)
    verdict = gate.judge_validation(gate.Levels.of(robot), v)
    v.update(warning_mm=verdict.warning_mm, alarm_mm=verdict.alarm_mm, passed=verdict.passed)
    recal_id, targets = recal.id, v.get("targets_deg")
    if repository.compare_and_set(
        db,
        recal,
        S.SOLVING,
        state=S.AWAITING_APPROVAL,
        candidate_version_id=version.id,
        validation=v,
    ):
        gate.record(db, version, verdict, recalibration_id=recal_id, targets_deg=targets)


def of_session(db: Session, ms: MeasurementSession) -> RecalibrationOut | None:
    """The recalibration an uploaded tracker session made, as the API shows it (the session
    page's verdict and next step); None for other sessions."""
    if ms.source != TRACKER_SOURCE:
        return None
    recal = repository.of_session(db, ms.id)
    return None if recal is None else describe(db, recal)
