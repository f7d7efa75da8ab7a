"""What uploaded sessions share on their way through the approval gate. Never commits.

A tracker session (:mod:`app.recalibration.tracker`) and a point-constraint session
(:mod:`app.recalibration.constraints`) are uploaded for a robot as ``multical.session/2``
documents and take the same path:

    upload ──> solving ──(solve task: identification on the kept readings, the held-out
      readings scored, the verdict recorded)──> awaiting_approval ──(operator: approve,
      through the approval gate)──> active (-> superseded)   (or rejected / failed / cancelled)

Here: the refusals every upload makes before it stores anything (the format, a section of
another kind, the robot's model), the one store of the session and its ``recalibrations``
row, what the task reads back (the active version's flange table, the cell's rod, the
device frame carried over), the held-out statistics, the candidate as the
``multical.result/1`` every consumer of a version reads, and the store of the candidate with
its recorded verdict. Each kind module holds only its parse, its split and its solve.

**The split.** Every ``HOLD_OUT_EVERY``-th reading (the 4th, 8th, ...) of a sequence is
held out, the others identify: the same document always gives the same split, and a session
measured along a path is held out along all of it. A tracker session's sequence is the whole
session; a point-constraint session's is each placement's socket, so every one keeps readings.

**The candidate** carries the identified flange table, the cell's current rod, and the
device frame ``T_base_W`` from the active version (else the fixture's installed pose): the
uploaded kinds do not see the MultiCal device. The kind's own result is kept beside it (its
standard errors are not carried into the result/1 block, which makes no accuracy
prediction). On approval the version gets a check set whose first check is its baseline.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar, cast

import numpy as np
from sqlalchemy.orm import Session

from app.errors import ProblemError
from app.models import MeasurementSession, Recalibration, Robot, User
from app.models.jobs import RecalibrationState
from app.queue import Queue, after_commit
from app.recalibration import repository
from app.recalibration.schemas import RecalibrationOut
from app.recalibration.service import (
    SOLVE_TASK,
    UPLOADED_WORDS,
    UploadedKind,
    describe,
    fail,
)
from app.robots import gate, kinematics
from app.robots import service as robots
from app.robots.schemas import ParameterVersionCreate
from app.schemas import require_finite
from app.sessions.service import OTHER_KINDS, UPLOADED_SOURCES, uploaded_document
from multical.identify.identifiability import Identifiability
from multical.identify.parameters import POSE_NAMES
from multical.identify.result import CalibrationResult
from multical.measurement.errors import InputError
from multical.observability.indices import observability_from_singular_values
from multical.robots.model import Robot as LibraryRobot
from multical.robots.rod import Rod as LibraryRod

S = RecalibrationState
FORMAT_V2 = "multical.session/2"
HOLD_OUT_EVERY = 4
"""Every 4th reading is held out for the validation (module doc)."""
T = TypeVar("T")


def held_out(n: int) -> tuple[list[int], list[int]]:
    """(kept, held out) reading indices of a sequence of ``n`` readings (module doc)."""
    out = [i for i in range(n) if i % HOLD_OUT_EVERY == HOLD_OUT_EVERY - 1]
    return [i for i in range(n) if i % HOLD_OUT_EVERY != HOLD_OUT_EVERY - 1], out


def held_out_within(groups: Sequence[Hashable]) -> tuple[list[int], list[int]]:
    """(kept, held out) reading indices when reading i belongs to ``groups[i]``: the split
    of :func:`held_out` within each group, in the readings' order (module doc)."""
    seen: dict[Hashable, int] = {}
    kept: list[int] = []
    out: list[int] = []
    for i, g in enumerate(groups):
        k = seen[g] = seen.get(g, -1) + 1
        (out if k % HOLD_OUT_EVERY == HOLD_OUT_EVERY - 1 else kept).append(i)
    return kept, out


def problem(exc: InputError, where: str = "body") -> ProblemError:
    """The library's refusal as the API's 422, the field under ``where``."""
    return ProblemError(422, exc.reason, field=f"{where}.{exc.field}" if exc.field else where)


def check_document(doc: dict[str, Any], kind: str, what: str, model: str) -> None:
    """The refusals before the library reads a ``kind`` section (``what``: its readings, in
    words): the format, a section of the other kind (alone: its own route; beside: a mixed
    session the service does not identify), device readings, the robot's model."""
    require_finite(doc, "body")
    if doc.get("format") != FORMAT_V2:
        raise ProblemError(
            422,
            f"is {doc.get('format')!r}; a {what} session is a {FORMAT_V2!r} document with a "
            f"{kind!r} section (multical import writes one)",
            field="body.format",
        )
    others = [k for k in OTHER_KINDS if k != kind and k in doc]
    if kind not in doc:
        if others:
            raise ProblemError(
                422, f"is not identified on this route: {OTHER_KINDS[others[0]]}",
                field=f"body.{others[0]}",
            )  # fmt: skip
        missing = "device readings" if "measurements" in doc else "nothing to identify"
        raise ProblemError(
            422,
            f"is missing ({missing}); give the {what} (device readings are uploaded with "
            "POST /api/v1/sessions)",
            field=f"body.{kind}",
        )
    for other in [*others, "measurements"]:
        if other in doc:
            beside = "device readings" if other == "measurements" else f"a {other!r} section"
            raise ProblemError(
                422,
                f"{beside} beside the {what} would be dropped: the service identifies {what} "
                "alone; upload each kind on its own route, or identify the mixed session "
                "with `multical calibrate`",
                field=f"body.{other}",
            )
    robot = doc.get("robot")
    given = robot.get("model") if isinstance(robot, dict) else None
    if given is not None and given != model:
        raise ProblemError(
            422,
            f"is {given!r}; the robot is a {model!r}: upload the session for the robot it "
            "was measured on",
            field="body.robot.model",
        )


class Readings(Protocol):
    """What :func:`upload` reads of a kind's library session."""

    @property
    def n_readings(self) -> int: ...


R = TypeVar("R", bound=Readings)


def upload(
    db: Session,
    queue: Queue | None,
    robot: Robot,
    doc: dict[str, Any],
    note: str,
    actor: User,
    source: str,
    parse: Callable[[dict[str, Any], LibraryRobot, str], R],
    plan: Callable[[R], dict[str, Any]],
) -> Recalibration:
    """Store the session (``parse``: the kind's validation, 422 naming the field) and the
    recalibration (``plan``: its plan of the parsed session) that identifies it on the task
    queue. 409 while another recalibration of the robot is open, or when the cell has no
    current rod or fixture or the device frame is unknown (the candidate needs them)."""
    assert source in UPLOADED_SOURCES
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
    setup: dict[str, Any] = {
        "robot": {"model": robot.model, "mdh": robot.nominal_mdh,
                  "joint_limits_deg": robot.joint_limits_deg},
        source: doc[source],
    }  # fmt: skip
    if active is not None:
        setup["parameter_version_id"] = active.id
    ms = MeasurementSession(
        cell_id=cell.id,
        robot_id=robot.id,
        rod_id=rod.id,
        fixture_id=fixture.id,
        kind="calibration",
        source=source,
        setup=setup,
        note=note,
        created_by_id=actor.id,
    )
    db.add(ms)
    db.flush()
    recal = Recalibration(
        cell_id=cell.id,
        robot_id=robot.id,
        state=S.SOLVING,
        plan={**plan(session), "hold_out_every": HOLD_OUT_EVERY},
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
class Inputs(Generic[T]):
    """What an uploaded session's solve needs; ``session``: the library's session (the
    robot's nominal flange model)."""

    kind: UploadedKind  # the session's source
    recal_id: int
    attempt: int
    session: T
    before_mdh: np.ndarray  # (N, 5) the active version's flange table (else nominal), mm/rad
    rod: LibraryRod
    T_base_W: np.ndarray  # (4, 4) carried over: the active version's, else the fixture's


@dataclass(frozen=True)
class Solved:
    result: dict[str, Any]  # multical.result/1, with the kind's own result
    validation: dict[str, Any]


@dataclass(frozen=True)
class Failed:
    reason: str


def inputs(
    db: Session, recal: Recalibration, parse: Callable[[dict[str, Any], LibraryRobot], T]
) -> Inputs[T] | None:
    """Read what the solve needs (``parse``: the library's parse of the stored document);
    None, and the recalibration failed, when its session, rod or fixture is gone."""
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
        session = parse(uploaded_document(ms), kinematics.library_robot(robot))
        before = kinematics.library_robot(robot, previous.mdh if previous else None).mdh
        T_base_W = kinematics.best_T_base_W(fixture, previous)
    except (ValueError, ProblemError) as exc:
        fail(db, recal, S.SOLVING, f"cannot identify: {getattr(exc, 'detail', exc)}")
        return None
    return Inputs(
        cast(UploadedKind, ms.source),
        recal.id,
        recal.attempt,
        session,
        np.asarray(before),
        kinematics.library_rod(rod),
        np.asarray(T_base_W),
    )


def stats(prefix: str, errors: np.ndarray) -> dict[str, Any]:
    """The validation's numbers of one model on the held-out readings (``errors``: (n,) mm)."""
    return {
        f"{prefix}_rms_mm": float(np.sqrt(np.mean(errors**2))),
        f"{prefix}_mean_mm": float(errors.mean()),
        f"{prefix}_max_mm": float(errors.max()),
        f"errors_{prefix}_mm": errors.round(6).tolist(),
    }


def fit_stats(residual_mm: np.ndarray) -> dict[str, float]:
    """The identification's residuals (``residual_mm``: (n, 3) mm) as the validation keeps
    them."""
    d = np.linalg.norm(np.asarray(residual_mm, float), axis=1)
    return {
        "residual_rms_mm": float(np.sqrt(np.mean(d**2))),
        "residual_mean_mm": float(d.mean()),
        "residual_max_mm": float(d.max()),
    }


@dataclass(frozen=True)
class Identified:
    """An uploaded kind's identification, as much of it as a multical.result/1 carries.

    robot, nominal : calibrated and nominal flange models; errors : {MDH error name: value}
    mm / rad; residual_mm : (n, 3) the identification's residuals, mm; rank : of the
    identified unknowns; carried : the warning that says what is carried over."""

    robot: LibraryRobot
    nominal: LibraryRobot
    errors: dict[str, float]
    identifiability: Identifiability
    residual_mm: np.ndarray
    rank: int
    success: bool
    message: str
    iterations: int
    warnings: list[str]
    carried: str


def as_result(
    ident: Identified, rod: LibraryRod, T_base_W: np.ndarray, n: int, options: dict[str, Any]
) -> dict[str, Any]:
    """The identification as the multical.result/1 a version carries (module doc): the
    identified errors without standard errors, ``T_base_W`` carried over."""
    names = list(ident.errors) + list(POSE_NAMES)
    sv = np.asarray(ident.identifiability.singular_values, float)
    res = CalibrationResult(
        robot=ident.robot,
        nominal=ident.nominal,
        rod=rod,
        T_base_W=np.asarray(T_base_W, float),
        names=names,
        x=np.array(list(ident.errors.values()) + [0.0] * 6),
        std_errors=np.full(len(names), np.nan),
        correlation=np.eye(len(names)),
        residual_mm=np.asarray(ident.residual_mm, float),
        observability=observability_from_singular_values(sv[sv > 0] if (sv > 0).any() else sv, n),
        rank=ident.rank,
        sigma_mm=float("nan"),
        success=ident.success,
        message=ident.message,
        iterations=ident.iterations,
        cost=float(0.5 * np.sum(np.asarray(ident.residual_mm) ** 2)),
        warnings=[*ident.warnings, ident.carried],
        options={**options, "hold_out_every": HOLD_OUT_EVERY},
    )
    return res.to_dict()


def store(db: Session, inputs: Inputs[Any], outcome: Solved | Failed) -> None:
    """The candidate version and its recorded verdict; then ``awaiting_approval``."""
    recal = repository.still_solving(db, inputs.recal_id, inputs.attempt)  # locked
    if recal is None:
        return
    if isinstance(outcome, Failed):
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
                note=f"{UPLOADED_WORDS[inputs.kind].session} {recal.session_id}",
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
    """The recalibration an uploaded session made, as the API shows it (the session page's
    verdict and next step); None for other sessions."""
    if ms.source not in UPLOADED_SOURCES:
        return None
    recal = repository.of_session(db, ms.id)
    return None if recal is None else describe(db, recal)
