"""The task side of the workflow: planning, identification, validation. Never commits.

An adaptive recalibration (``plan["format"] == "multical.adaptive/1"``, see
:mod:`multical.planning.adaptive`) plans one batch at a time: the plan task runs after every
batch, identifies from what is measured, predicts the TCP error over the workspace, and
either hands the cell the next batch (at the mounted position: straight to ``measuring``;
elsewhere: ``awaiting_mount``) or stops (``solving``) when the prediction reaches the target
or the budget is spent, the stop and its reason recorded in the plan.

Planning and identification take seconds, so each runs in three steps, each its own
function for the task in :mod:`app.recalibration.tasks` to call: read what it needs in one
transaction (``*_inputs``; None when there is nothing to do), compute outside any
transaction (pure: no session), and store the outcome in a second transaction with a
compare-and-set on the attempt read in the first (``store_*``), so a duplicate run is
harmless. A failure becomes the recalibration's ``failed`` state with the reason, not a
retry: an infeasible cell or a singular identification does not improve by repeating.
"""

from __future__ import annotations

import hashlib
import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session

from app.models import Job, MeasurementSession, ParameterVersion
from app.models.jobs import JobPurpose, JobState, RecalibrationState
from app.monitoring import service as monitoring
from app.queue import Queue, after_commit
from app.recalibration import constraints, repository, tracker, uploaded
from app.recalibration.service import SOLVE_TASK, fail, is_adaptive, position_job, uploaded_kind
from app.robots import gate, kinematics
from app.robots import service as robots
from app.robots.schemas import ParameterVersionCreate
from app.sessions.service import export
from multical.identify.calibrate import calibrate
from multical.kinematics.mdh import fk_tcp
from multical.measurement.errors import InputError
from multical.planning.adaptive import advance_plan
from multical.planning.plan import PlanCriterion, make_plan
from multical.planning.pool import Pool, generate_pool
from multical.planning.taskspace import DeviceNoise
from multical.planning.timing import TimeModel

S = RecalibrationState
Array = NDArray[np.float64]

MIN_PER_POSITION = 2
"""Every mounting position gets at least this many configurations (the workflow mounts the
device at all five; DETMAX alone may leave one out)."""

PLAN_CRITERION: PlanCriterion = "I"
"""The task-space criterion: it calibrates independent simulated robots to a lower mean TCP
error than DETMAX-O1 at the same configuration count (docs/planning.md), at about the same
planning time (it starts from the O1 set)."""


@dataclass(frozen=True)
class Failed:
    """A computation's failure, with the reason the operator reads."""

    reason: str


def reason_of(exc: Exception) -> str:
    if isinstance(exc, InputError):
        return f"{exc.field}: {exc.reason}" if exc.field else exc.reason
    return f"{type(exc).__name__}: {exc}"


def plan_order(plan: dict[str, Any], home: int) -> list[int]:
    """The plan's mounting order with the home position last (the device stays for checks)."""
    order = [int(p["position"]) for p in plan["positions"]]
    return [p for p in order if p != home] + ([home] if home in order else [])


# -- planning -------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlanInputs:
    recal_id: int
    attempt: int
    robot: Any  # multical.robots.model.Robot
    rod: Any  # multical.robots.rod.Rod
    cell: Any  # multical.planning.collision.Cell
    home: int
    n: int
    adaptive: dict[str, Any] | None = None  # the adaptive plan so far (multical.adaptive/1)
    done: int = 0  # batches measured (adaptive)
    session: dict[str, Any] | None = None  # their readings (multical.session/1; adaptive)
    learned: dict[str, Any] | None = None  # the cell's measured time per configuration


LEARN_MAX_GAP_S = 120.0
"""Intervals between consecutive readings of a job longer than this are pauses (a stop, a
retry), not the per-configuration cycle: left out of the learned time."""


def learned_cycle(times: list[list[Any]]) -> dict[str, Any] | None:
    """The cell's real per-configuration time from its past calibration jobs' readings (each
    job's ``measured_at`` in order): the median interval between consecutive readings (move,
    approach, alignment, reading, retreat; pauses over ``LEARN_MAX_GAP_S`` left out). None
    before any job has two timed readings."""
    gaps = [(b - a).total_seconds() for job in times for a, b in itertools.pairwise(job)]
    gaps = [g for g in gaps if 0 < g <= LEARN_MAX_GAP_S]
    if not gaps:
        return None
    return {
        "per_configuration_s": round(float(np.median(gaps)), 3),
        "p10_p90_s": [round(float(q), 3) for q in np.quantile(gaps, [0.1, 0.9])],
        "intervals": len(gaps),
        "jobs": sum(1 for job in times if len(job) > 1),
    }


def _with_learned(doc: dict[str, Any], learned: dict[str, Any] | None) -> dict[str, Any]:
    """The plan with the learned cycle beside the time model's (its moves and measuring per
    configuration) and the cell time it gives (switches as modelled)."""
    n = sum(len(p["targets"]) for p in doc.get("positions", []))
    est = doc.get("estimated_cell_time_s")
    if learned is None or not n or est is None:
        return doc
    breakdown = doc.get("time_breakdown_s") or {}
    if breakdown:
        switching = float(breakdown.get("switching", 0.0))
    else:  # adaptive: per batch; a switch for each new position
        mounts = len({p["position"] for p in doc["positions"]})
        switching = TimeModel().switch_s * max(0, mounts - 1)
    model_s = (float(est) - switching) / n
    total_s = n * learned["per_configuration_s"] + switching
    return {
        **doc,
        "learned_time": {
            **learned,
            "model_per_configuration_s": round(model_s, 3),
            "ratio_to_model": round(learned["per_configuration_s"] / model_s, 3),
            "estimated_cell_time_min": round(total_s / 60.0, 3),
        },
    }


def plan_inputs(db: Session, recal_id: int) -> PlanInputs | None:
    recal = repository.find(db, recal_id)
    if recal is None or recal.state != S.PLANNING:
        return None
    robot = robots.get_robot(db, recal.robot_id)
    rod = robots.current_rod(db, robot.cell_id)
    fixture = robots.current_fixture(db, robot.cell_id)
    active = robots.active_version(db, robot.id)
    try:
        if rod is None or fixture is None:
            raise ValueError("the cell needs a current rod and fixture")
        adaptive = recal.plan if is_adaptive(recal) else None
        session = None
        if adaptive is not None and recal.step and recal.session_id is not None:
            ms = db.get(MeasurementSession, recal.session_id)
            session = export(db, ms) if ms is not None else None
        return PlanInputs(
            recal.id,
            recal.attempt,
            kinematics.library_robot(robot, active.mdh if active else None),
            kinematics.library_rod(rod),
            kinematics.planning_cell(fixture, kinematics.best_T_base_W(fixture, active)),
            fixture.home_position,
            recal.n_configurations,
            adaptive,
            recal.step,
            session,
            learned_cycle(repository.calibration_reading_times(db, robot.cell_id)),
        )
    except Exception as exc:
        fail(db, recal, S.PLANNING, f"cannot plan: {reason_of(exc)}")
        return None


_POOLS: dict[str, Pool] = {}
"""Pools by their inputs (the pool is deterministic; an adaptive plan needs it after every
batch, and generating it takes seconds). Another process generates the same pool again."""


def _pool(inputs: PlanInputs) -> Pool:
    robot, rod, cell = inputs.robot, inputs.rod, inputs.cell
    parts = (rod.tcp_mdh(robot.mdh), robot.joint_limits_rad, cell.T_base_W, cell.fixture_W_mm)
    raw = b"".join(np.ascontiguousarray(a, dtype=float).tobytes() for a in parts)
    key = hashlib.sha1(raw).hexdigest()
    if key not in _POOLS:
        while len(_POOLS) >= 4:
            _POOLS.pop(next(iter(_POOLS)))
        _POOLS[key] = generate_pool(robot, rod, cell)
    return _POOLS[key]


def plan(inputs: PlanInputs) -> dict[str, Any] | Failed:
    """DETMAX over the pool (multical.plan/1), or the adaptive plan's next batch or stop
    (multical.adaptive/1), or why not."""
    if inputs.adaptive is not None:
        try:
            return advance_plan(
                inputs.adaptive,
                inputs.done,
                inputs.robot,
                inputs.rod,
                inputs.cell,
                inputs.session,
                pool=_pool(inputs),
            )
        except Exception as exc:
            return Failed(f"adaptive planning failed: {reason_of(exc)}")
    try:
        return make_plan(
            inputs.robot,
            inputs.rod,
            inputs.cell,
            inputs.n,
            criterion=PLAN_CRITERION,
            seed=inputs.recal_id,
            min_per_position=MIN_PER_POSITION,
        ).to_dict()
    except Exception as exc:  # an infeasible cell: fail with the reason, don't retry
        return Failed(f"planning failed: {reason_of(exc)}")


def store_plan(
    db: Session, inputs: PlanInputs, outcome: dict[str, Any] | Failed, queue: Queue | None = None
) -> None:
    recal = repository.find(db, inputs.recal_id)
    if recal is None or recal.attempt != inputs.attempt:
        return
    if isinstance(outcome, Failed):
        fail(db, recal, S.PLANNING, outcome.reason)
        return
    outcome = _with_learned(outcome, inputs.learned)
    if inputs.adaptive is not None:
        store_batch(db, queue, inputs, outcome)
        return
    repository.compare_and_set(
        db,
        recal,
        S.PLANNING,
        state=S.AWAITING_MOUNT,
        plan=outcome,
        position_order=plan_order(outcome, inputs.home),
        step=0,
    )


def store_batch(db: Session, queue: Queue | None, inputs: PlanInputs, doc: dict[str, Any]) -> None:
    """The adaptive plan's outcome: stopped -> ``solving``; the next batch at the mounted
    position -> ``measuring`` (its job handed to the gateway at once); elsewhere ->
    ``awaiting_mount``."""
    recal = repository.find(db, inputs.recal_id)
    assert recal is not None
    if doc["stopped"] is not None:
        if repository.compare_and_set(db, recal, S.PLANNING, state=S.SOLVING, plan=doc):
            after_commit(db, queue, SOLVE_TASK, recal.id)
        return
    batch = doc["positions"][-1]
    order = [int(b["position"]) for b in doc["positions"]]
    mounted = order[-2] if inputs.done and len(order) >= 2 else None
    if batch["position"] == mounted:
        if repository.compare_and_set(
            db, recal, S.PLANNING, state=S.MEASURING, plan=doc, position_order=order
        ):
            position_job(db, recal, batch["position"], batch["targets"], recal.created_by_id)
        return
    repository.compare_and_set(
        db, recal, S.PLANNING, state=S.AWAITING_MOUNT, plan=doc, position_order=order
    )


# -- identification -------------------------------------------------------------------------


@dataclass(frozen=True)
class SolveInputs:
    recal_id: int
    attempt: int
    session: dict[str, Any]  # multical.session/1
    weighted: bool = False  # the adaptive policy: the noise model its prediction assumed


@dataclass(frozen=True)
class Solved:
    result: dict[str, Any]  # multical.result/1
    residual_rms_mm: float
    n_readings: int


UPLOADED_INPUTS = {"tracker": tracker.inputs, "constraints": constraints.inputs}
UPLOADED_SOLVE: dict[str, Callable[[Any], uploaded.Solved | uploaded.Failed]] = {
    "tracker": tracker.solve,
    "constraints": constraints.solve,
}
"""Each uploaded kind's task steps (:mod:`app.recalibration.uploaded`), by its source."""


def solve_inputs(db: Session, recal_id: int) -> SolveInputs | uploaded.Inputs[Any] | None:
    """What the solve needs (an uploaded session's: :mod:`app.recalibration.uploaded`)."""
    recal = repository.find(db, recal_id)
    if recal is None or recal.state != S.SOLVING or recal.session_id is None:
        return None
    kind = uploaded_kind(recal)
    if kind is not None:
        return UPLOADED_INPUTS[kind](db, recal)
    ms = db.get(MeasurementSession, recal.session_id)
    assert ms is not None
    return SolveInputs(recal.id, recal.attempt, export(db, ms), is_adaptive(recal))


def solve(
    inputs: SolveInputs | uploaded.Inputs[Any],
    on_step: constraints.Step | None = None,
) -> Solved | Failed | uploaded.Solved | uploaded.Failed:
    """Identify from all positions' readings (weighted by the device's noise model for an
    adaptive recalibration: its predictions assume that identification), or from an
    uploaded session's kept readings (:func:`app.recalibration.tracker.solve`,
    :func:`app.recalibration.constraints.solve`, which reports its cross-validation's steps
    to ``on_step``)."""
    if isinstance(inputs, uploaded.Inputs):
        if inputs.kind == "constraints":
            return constraints.solve(inputs, on_step)
        return UPLOADED_SOLVE[inputs.kind](inputs)
    try:
        noise = DeviceNoise().noise_model() if inputs.weighted else None
        result = calibrate(inputs.session, noise=noise)
        doc = result.to_dict()
    except Exception as exc:
        return Failed(f"identification failed: {reason_of(exc)}")
    r = np.asarray(result.residual_mm, float)
    return Solved(doc, float(np.sqrt(np.mean(np.sum(r**2, axis=1)))), len(r))


def store_solution(
    db: Session,
    inputs: SolveInputs | uploaded.Inputs[Any],
    outcome: Solved | Failed | uploaded.Solved | uploaded.Failed,
) -> None:
    """The candidate version, its check set (not current: it becomes current on approval)
    and the validation check that measures it; then ``validating``. An uploaded session's:
    the candidate and its verdict on the held-out readings; then ``awaiting_approval``."""
    if isinstance(inputs, uploaded.Inputs):
        assert isinstance(outcome, uploaded.Solved | uploaded.Failed)
        uploaded.store(db, inputs, outcome)
        return
    assert isinstance(outcome, Solved | Failed)
    recal = repository.still_solving(db, inputs.recal_id, inputs.attempt)  # locked
    if recal is None:
        return
    if isinstance(outcome, Failed):
        fail(db, recal, S.SOLVING, outcome.reason)
        return
    robot = robots.get_robot(db, recal.robot_id)
    version = robots.create_parameter_version(
        db,
        robot,
        ParameterVersionCreate(
            result=outcome.result, session_id=recal.session_id, note=f"recalibration {recal.id}"
        ),
        recal.created_by_id,
    )
    try:
        cs = monitoring.new_check_set(db, robot, version, current=False)
    except Exception as exc:
        fail(db, recal, S.SOLVING, f"no validation targets: {reason_of(exc)}")
        return
    cell = robots.get_cell(db, recal.cell_id)
    job = monitoring.make_check_job(
        db, cell, robot, cs, JobPurpose.VALIDATION, recalibration_id=recal.id
    )
    validation: dict[str, Any] = {
        "job_id": job.id,
        "check_set_id": cs.id,
        "targets_deg": cs.targets_deg,
        "o3_mm": cs.o3_mm,
        "residual_rms_mm": outcome.residual_rms_mm,
        "n_readings": outcome.n_readings,
    }
    repository.compare_and_set(
        db,
        recal,
        S.SOLVING,
        state=S.VALIDATING,
        candidate_version_id=version.id,
        validation=validation,
    )


# -- validation -----------------------------------------------------------------------------


def model_error_vectors_W_mm(
    version: ParameterVersion, home_W_mm: Array, q_deg: Array, d_mm: Array
) -> Array:
    """(n, 3) T_W_base f(q_i) - (P_home + d_i) per reading: the version's TCP error at the
    validation targets (W, mm), in the version's own identified device frame."""
    model = kinematics.check_model(version)
    T = np.asarray(model.T_base_W)
    tcp_W = (fk_tcp(np.asarray(model.tcp_mdh), np.deg2rad(q_deg)) - T[:3, 3]) @ T[:3, :3]
    return np.asarray(tcp_W - (home_W_mm + d_mm))


def model_errors_mm(
    version: ParameterVersion, home_W_mm: Array, q_deg: Array, d_mm: Array
) -> Array:
    """|T_W_base f(q_i) - (P_home + d_i)| per reading: the version's absolute TCP error at
    the validation targets (mm), in the version's own identified device frame."""
    return np.asarray(
        np.linalg.norm(model_error_vectors_W_mm(version, home_W_mm, q_deg, d_mm), axis=1)
    )


def device_split(errors_W_mm: Array | None) -> dict[str, Any]:
    """The active version's errors at the validation targets, (n, 3) W mm, split as a check
    splits them (multical.monitoring.check): their common translation is the **device
    offset** (the device or fixture moved since that version was calibrated: not the robot's
    error), what remains per target the **robot error** (``before_robot_*``). A device that
    was knocked shows as a large offset over a small robot error, where the absolute
    ``before_*`` numbers mix the two."""
    if errors_W_mm is None:
        return {"device_offset_mm": None, "device_offset_W_mm": None,
                "before_robot_rms_mm": None, "before_robot_max_mm": None,
                "errors_before_robot_mm": None}  # fmt: skip
    offset = errors_W_mm.mean(axis=0)
    robot = np.linalg.norm(errors_W_mm - offset, axis=1)
    return {
        "device_offset_mm": float(np.linalg.norm(offset)),
        "device_offset_W_mm": offset.round(6).tolist(),
        "before_robot_rms_mm": float(np.sqrt(np.mean(robot**2))),
        "before_robot_max_mm": float(robot.max()),
        "errors_before_robot_mm": robot.round(6).tolist(),
    }


def _stats(prefix: str, errors: Array | None) -> dict[str, Any]:
    if errors is None:
        return {f"{prefix}_rms_mm": None, f"{prefix}_max_mm": None, f"errors_{prefix}_mm": None}
    return {
        f"{prefix}_rms_mm": float(np.sqrt(np.mean(errors**2))),
        f"{prefix}_max_mm": float(errors.max()),
        f"errors_{prefix}_mm": errors.round(6).tolist(),
    }


def validate(db: Session, recal_id: int) -> None:
    """The candidate's and the previous version's absolute TCP error at the validation
    targets, judged by the approval gate against the robot's levels now and recorded (the
    frozen verdict), the previous one's split into the device's offset and the robot's error
    (:func:`device_split`); then ``awaiting_approval`` (pass or fail: the operator decides,
    the gate holds the approval)."""
    recal = repository.find(db, recal_id)
    if recal is None or recal.state != S.VALIDATING or recal.validation is None:
        return
    job = db.get(Job, recal.validation["job_id"])
    if job is None or job.state != JobState.COMPLETED:
        return
    robot = robots.get_robot(db, recal.robot_id)
    fixture = robots.current_fixture(db, recal.cell_id)
    new = db.get(ParameterVersion, recal.candidate_version_id)
    assert fixture is not None and new is not None
    old = db.get(ParameterVersion, recal.previous_version_id) if recal.previous_version_id else None
    q, d = monitoring.job_readings(db, job)
    home = np.asarray(fixture.positions_mm[int(job.position or 1) - 1], float)
    v = dict(recal.validation)
    v.update(_stats("after", model_errors_mm(new, home, q, d)))
    before = model_error_vectors_W_mm(old, home, q, d) if old is not None else None
    v.update(_stats("before", np.linalg.norm(before, axis=1) if before is not None else None))
    v.update(device_split(before))
    verdict = gate.judge_validation(gate.Levels.of(robot), v)
    v.update(warning_mm=verdict.warning_mm, alarm_mm=verdict.alarm_mm, passed=verdict.passed)
    recal_id, targets = recal.id, v.get("targets_deg")
    if repository.compare_and_set(
        db, recal, S.VALIDATING, state=S.AWAITING_APPROVAL, validation=v
    ):  # recorded once: a duplicate task's compare-and-set fails
        gate.record(db, new, verdict, recalibration_id=recal_id, job_id=job.id, targets_deg=targets)
