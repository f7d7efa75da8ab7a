"""The five-position recalibration workflow, a persisted state machine. Never commits.

    planning ──(plan task)──> awaiting_mount(p) ──(operator: confirm_mount p)──> measuring(p)
      ──(gateway completes p's job: position_done)──> awaiting_mount(next p) ... ──(last p)──>
      solving ──(solve task: identification, candidate version, validation check)──>
      validating ──(gateway completes the validation check)──(validate task)──>
      awaiting_approval ──(operator: approve, through the approval gate)──> active
      ──(a later version of the robot is activated)──> superseded
    (reject -> rejected; cancel -> cancelled; a task's or the gateway's failure -> failed)

A tracker or point-constraint session uploaded for the robot
(:mod:`app.recalibration.tracker`, :mod:`app.recalibration.constraints`; what they share:
:mod:`app.recalibration.uploaded`) enters at ``solving``; its solve judges the candidate on
the session's held-out readings and goes straight to ``awaiting_approval``, approved through
the same gate.

The plan comes from the planner (DETMAX over the pool, ordered for cell time) with the home
position moved last, so the device ends where the checks run: the validation check measures
the candidate's check targets there, and its readings become the check baseline on approval.

The adaptive policy (``policy="adaptive"``: :mod:`multical.planning.adaptive`) plans one batch
at a time, and ``position_order`` / ``step`` count batches (a position may have several):

    planning ──> awaiting_mount(p) ──> measuring(p) ──(batch done)──> planning (predict; next?)
      ──> measuring(p) (the next batch at the mounted position: no mount)
        | awaiting_mount(q) (the next batch elsewhere)
        | solving (the prediction reached the target, or the budget is spent: ``stopped``)

The target is the robot's warning level / ``WARNING_TARGET_FACTOR`` unless the operator sets
one; the budget is ``n_configurations``; the home position is mounted last (the validation
check runs there). Stopping on the budget says so (``target_reached`` false); either way the
candidate is validated and goes through the approval gate as any other.
Every state lives in the ``recalibrations`` row; every transition below is a compare-and-set
on (state, attempt) (:func:`app.recalibration.repository.compare_and_set`), so a task that
runs twice after a crash changes nothing the second time, and the recovery sweep can simply
re-enqueue whatever a state is waiting for. The task-side transitions (planned, solved,
validated) are in :mod:`app.recalibration.compute`.

What the operator reads (the next step, the progress) is written here once, for the API and
the dashboard's first render alike (:func:`describe`).
"""

from __future__ import annotations

import logging
from typing import Any, Literal, NamedTuple

from sqlalchemy.orm import Session

from app import audit
from app.errors import ProblemError, not_found
from app.models import (
    CheckSet,
    Job,
    JobTarget,
    ParameterVersion,
    Recalibration,
    Robot,
    User,
    utcnow,
)
from app.models.jobs import (
    RECALIBRATION_FINAL,
    JobKind,
    JobPurpose,
    JobState,
    RecalibrationState,
)
from app.monitoring import service as monitoring
from app.queue import Queue, after_commit
from app.recalibration import interlock, repository
from app.recalibration.schemas import (
    AdaptiveBatchOut,
    AdaptiveOut,
    RecalibrationOut,
    RecalibrationProgress,
    VerdictOut,
)
from app.robots import gate, kinematics
from app.robots import service as robots
from app.sessions.service import new_gateway_session
from multical.planning.adaptive import (
    ADAPTIVE_FORMAT,
    WARNING_TARGET_FACTOR,
    new_adaptive_plan,
    target_from_warning,
)

log = logging.getLogger("multical.recalibration")

S = RecalibrationState
PLAN_TASK = "jobs.plan_recalibration"
SOLVE_TASK = "jobs.solve_recalibration"
VALIDATE_TASK = "jobs.validate_recalibration"
"""Task names (stable: the recovery sweep and running queues know them by these)."""

BUSY = (S.PLANNING, S.SOLVING, S.VALIDATING)


def _conflict() -> ProblemError:
    return ProblemError(409, "the recalibration changed meanwhile; reload", field="path")


# -- proposal -------------------------------------------------------------------------------


def propose(
    db: Session,
    queue: Queue | None,
    robot: Robot,
    n_configurations: int | None,
    actor: User | None,
    *,
    alarm_id: int | None = None,
    policy: str = "fixed",
    target_mm: float | None = None,
) -> Recalibration:
    """A new recalibration of ``robot``, planned on the task queue. policy : ``fixed`` (the
    DETMAX plan of ``n_configurations``) or ``adaptive`` (batches until the predicted error
    reaches ``target_mm``, default the warning level / 5, at most ``n_configurations``)."""
    running = repository.open_for_robot(db, robot.id)
    if running is not None:
        raise ProblemError(
            409,
            f"recalibration {running.id} of this robot is {running.state}; "
            "finish or cancel it first",
            field="body.robot_id",
        )
    cell = robots.get_cell(db, robot.cell_id, "body.robot_id")
    if robots.current_rod(db, cell.id) is None:
        raise ProblemError(409, "the cell has no current rod", field="body.robot_id")
    fixture = robots.current_fixture(db, cell.id)
    if fixture is None:
        raise ProblemError(409, "the cell has no current fixture", field="body.robot_id")
    active = robots.active_version(db, robot.id)
    kinematics.best_T_base_W(fixture, active)  # 409 if the device frame is unknown
    n = n_configurations or robot.recalibration_n
    plan = None
    if policy == "adaptive":
        source = (
            "set by the operator"
            if target_mm is not None
            else f"warning level {robot.warning_level_mm:.3f} mm / {WARNING_TARGET_FACTOR:g}"
        )
        target = target_mm if target_mm is not None else target_from_warning(robot.warning_level_mm)
        plan = new_adaptive_plan(target, n, target_source=source, end_at=fixture.home_position)
    ms = new_gateway_session(db, cell, "calibration", actor.id if actor else None)
    recal = Recalibration(
        cell_id=cell.id,
        robot_id=robot.id,
        state=S.PLANNING,
        plan=plan,
        n_configurations=n,
        session_id=ms.id,
        previous_version_id=active.id if active else None,
        alarm_id=alarm_id,
        created_by_id=actor.id if actor else None,
    )
    db.add(recal)
    db.flush()
    after_commit(db, queue, PLAN_TASK, recal.id)
    return recal


def propose_for_alarm(
    db: Session, queue: Queue | None, robot: Robot, alarm_id: int
) -> Recalibration | None:
    """An alarm proposes a recalibration (it waits for the operator's mount), unless one is
    open already or the cell cannot have one (logged; the alarm stands either way)."""
    if repository.open_for_robot(db, robot.id) is not None:
        return None
    try:
        with db.begin_nested():
            return propose(db, queue, robot, None, None, alarm_id=alarm_id)
    except ProblemError as exc:
        log.warning("robot %s: no recalibration proposed: %s", robot.id, exc.detail)
        return None


# -- the operator's and the gateway's transitions -------------------------------------------


def is_adaptive(recal: Recalibration) -> bool:
    """Planned batch by batch (module doc)."""
    return (recal.plan or {}).get("format") == ADAPTIVE_FORMAT


TRACKER_FORMAT = "multical.tracker-gate/1"
"""``plan["format"]`` of a recalibration made from an uploaded tracker session
(:mod:`app.recalibration.tracker`: solving -> awaiting_approval, no positions)."""
CONSTRAINTS_FORMAT = "multical.constraints-gate/1"
"""``plan["format"]`` of one made from an uploaded point-constraint session
(:mod:`app.recalibration.constraints`: the same states)."""
UploadedKind = Literal["tracker", "constraints"]
UPLOADED_FORMATS: dict[str, UploadedKind] = {
    TRACKER_FORMAT: "tracker",
    CONSTRAINTS_FORMAT: "constraints",
}


class UploadedWords(NamedTuple):
    """What the operator reads of an uploaded kind: the session, what its candidate is
    validated on, and the split."""

    session: str
    held_out: str
    split: str


UPLOADED_WORDS: dict[UploadedKind, UploadedWords] = {
    "tracker": UploadedWords(
        "tracker session",
        "held-out tracker points",
        "every 4th reading held out for the validation",
    ),
    "constraints": UploadedWords(
        "point-constraint session",
        "held-out point constraints",
        "every 4th reading of each placement's socket held out for the validation",
    ),
}


def uploaded_kind(recal: Recalibration) -> UploadedKind | None:
    """The kind of uploaded session it was made from (None: measured by the device)."""
    return UPLOADED_FORMATS.get((recal.plan or {}).get("format"))  # type: ignore[arg-type]


def is_uploaded(recal: Recalibration) -> bool:
    """Made from an uploaded tracker or point-constraint session (module doc)."""
    return uploaded_kind(recal) is not None


def current_position(recal: Recalibration) -> int | None:
    """The position to mount (or being measured), while positions remain."""
    order = list(recal.position_order or [])
    if recal.state in (S.AWAITING_MOUNT, S.MEASURING) and recal.step < len(order):
        return int(order[recal.step])
    return None


def confirm_mount(
    db: Session, recal: Recalibration, position: int, actor: User | None, by: str = "operator"
) -> Job:
    """The device is mounted at ``position`` (``by`` the operator, or the cell's PLC through
    its gateway): hand its targets to the gateway. Audited: a confirmation says a person
    left the cell with the device in place, and lets the robot move again."""
    if recal.state != S.AWAITING_MOUNT:
        raise ProblemError(
            409, f"the recalibration is {recal.state}, not awaiting a mount", field="path"
        )
    expected = current_position(recal)
    if position != expected:
        raise ProblemError(
            409,
            f"mount the device at position {expected} (step {recal.step + 1} of "
            f"{len(recal.position_order)}), not {position}",
            field="body.position",
        )
    interlock.require_stopped(db, recal)  # a person in the cell: production must be stopped
    assert recal.plan is not None
    if is_adaptive(recal):  # this batch's targets
        targets = recal.plan["positions"][recal.step]["targets"]
    else:
        targets = next(p["targets"] for p in recal.plan["positions"] if p["position"] == position)
    if not repository.compare_and_set(db, recal, S.AWAITING_MOUNT, state=S.MEASURING):
        raise _conflict()
    audit.record(
        db, actor, "recalibration.confirm_mount", "recalibration", recal.id, position=position,
        step=recal.step + 1, steps=len(recal.position_order), by=by, cell_id=recal.cell_id,
    )  # fmt: skip
    return position_job(db, recal, position, targets, actor.id if actor else None)


def mount_prompt(db: Session, cell_id: int) -> dict[str, Any] | None:
    """What the cell's PLC is asked to mount (``GET /api/v1/gateway/cell``): the
    recalibration awaiting a mount, its position, its step of how many, and whether the cell
    is stopped for it (``ready``; ``waiting`` says why not: the mount interlock). None when
    no mount is awaited."""
    recal = repository.awaiting_mount_of_cell(db, cell_id)
    position = None if recal is None else current_position(recal)
    if recal is None or position is None:
        return None
    waiting = interlock.mount_waiting(db, recal, position)
    return {
        "recalibration_id": recal.id,
        "position": position,
        "step": recal.step + 1,
        "steps": len(recal.position_order or []),
        "ready": waiting is None,
        "waiting": waiting,
    }


def confirm_mount_of_cell(
    db: Session, cell_id: int, recal_id: int, position: int
) -> tuple[Recalibration, bool]:
    """The cell's PLC says the device is mounted at ``position`` (a PLC's HMI button or a
    sensor, relayed by its gateway): :func:`confirm_mount`, the operator's confirmation,
    with its interlock. Answers the recalibration and whether the mount had been confirmed
    already (a retried call: the recalibration measures that position; nothing changes)."""
    recal = repository.find(db, recal_id)
    if recal is None or recal.cell_id != cell_id:  # another cell's is not there for it
        raise not_found(f"recalibration {recal_id}", "body.recalibration_id")
    if recal.state == S.MEASURING and current_position(recal) == position:
        return recal, True
    confirm_mount(db, recal, position, None, by="plc")
    return recal, False


def position_job(
    db: Session,
    recal: Recalibration,
    position: int,
    targets: list[dict[str, Any]],
    created_by_id: int | None,
) -> Job:
    """The gateway job measuring ``targets`` at ``position`` for the recalibration."""
    job = Job(
        cell_id=recal.cell_id,
        robot_id=recal.robot_id,
        kind=JobKind.CALIBRATION,
        purpose=JobPurpose.CALIBRATION,
        state=JobState.PENDING,
        position=position,
        session_id=recal.session_id,
        recalibration_id=recal.id,
        created_by_id=created_by_id,
    )
    db.add(job)
    db.flush()
    db.add_all(
        JobTarget(
            job_id=job.id,
            seq=i,
            position=position,
            joints_deg=t["joints_deg"],
            via_joints_deg=t.get("via_joints_deg"),
            approach_joints_deg=t.get("approach_joints_deg"),
        )
        for i, t in enumerate(targets)
    )
    return job


def job_completed(db: Session, queue: Queue | None, job: Job) -> None:
    """The gateway completed a job of a recalibration: the next mount, the solve, or (the
    validation check) the validation."""
    assert job.recalibration_id is not None
    recal = repository.get(db, job.recalibration_id)
    if job.purpose == JobPurpose.VALIDATION:
        if recal.state == S.VALIDATING:
            after_commit(db, queue, VALIDATE_TASK, recal.id)
        return
    if recal.state != S.MEASURING or current_position(recal) != job.position:
        return
    step = recal.step + 1
    if is_adaptive(recal):  # predict, then the next batch or the stop (the plan task)
        if repository.compare_and_set(db, recal, S.MEASURING, state=S.PLANNING, step=step):
            after_commit(db, queue, PLAN_TASK, recal.id)
        return
    if step < len(recal.position_order):
        repository.compare_and_set(db, recal, S.MEASURING, state=S.AWAITING_MOUNT, step=step)
    elif repository.compare_and_set(db, recal, S.MEASURING, state=S.SOLVING, step=step):
        after_commit(db, queue, SOLVE_TASK, recal.id)


def job_failed(db: Session, job: Job, reason: str) -> None:
    """A position's job failed at the gateway: ask for that mount again (the reason kept); a
    failed validation check fails the recalibration."""
    assert job.recalibration_id is not None
    recal = repository.get(db, job.recalibration_id)
    if recal.state == S.MEASURING:
        repository.compare_and_set(
            db, recal, S.MEASURING, state=S.AWAITING_MOUNT, reason=f"position failed: {reason}"
        )
    elif recal.state == S.VALIDATING:
        fail(db, recal, S.VALIDATING, f"the validation check failed at the gateway: {reason}")


def fail(db: Session, recal: Recalibration, expect: RecalibrationState, reason: str) -> bool:
    return repository.compare_and_set(
        db, recal, expect, state=S.FAILED, reason=reason, finished_at=utcnow()
    )


def cancel(db: Session, recal: Recalibration, actor: User | None, reason: str) -> Recalibration:
    if recal.state in RECALIBRATION_FINAL:
        raise ProblemError(409, f"the recalibration is {recal.state} already", field="path")
    repository.cancel_open_jobs(db, recal.id)
    if recal.candidate_version_id:
        v = db.get(ParameterVersion, recal.candidate_version_id)
        if v is not None and v.status == "candidate":
            v.status = "rejected"
    if not repository.compare_and_set(
        db, recal, recal.state, state=S.CANCELLED, reason=reason, finished_at=utcnow()
    ):
        raise _conflict()
    if actor is not None:
        audit.record(db, actor, "recalibration.cancel", "recalibration", recal.id, reason=reason)
    return recal


def reject(db: Session, recal: Recalibration, actor: User, reason: str) -> Recalibration:
    if recal.state != S.AWAITING_APPROVAL:
        raise ProblemError(409, f"the recalibration is {recal.state}", field="path")
    if recal.candidate_version_id:
        version = robots.get_version(db, recal.candidate_version_id)
        if version.status == "candidate":  # a rollback's version stays superseded
            robots.reject(db, version, actor)
    if not repository.compare_and_set(
        db,
        recal,
        S.AWAITING_APPROVAL,
        state=S.REJECTED,
        reason=reason,
        decided_by_id=actor.id,
        finished_at=utcnow(),
    ):
        raise _conflict()
    return recal


def approve(
    db: Session, recal: Recalibration, actor: User, override: gate.Override | None = None
) -> ParameterVersion:
    """Activate the candidate through the approval gate (a failed one only by an admin's
    override with a reason); its validation check set becomes the robot's current one, with
    the validation readings as baseline; earlier active recalibrations become superseded.
    The robot's alarms this answers are cleared by :mod:`app.reactions`."""
    if recal.state != S.AWAITING_APPROVAL:
        raise ProblemError(409, f"the recalibration is {recal.state}", field="path")
    assert recal.candidate_version_id is not None and recal.validation is not None
    version = robots.get_version(db, recal.candidate_version_id)
    verdict = gate.verdict(db, version)  # the recorded one: its latest validation's
    robots.activate(
        db,
        version,
        actor,
        override,
        revalidate=f"validating again (POST /api/v1/recalibrations/{recal.id}/revalidate)",
    )
    if is_uploaded(recal):  # no validation check at the device: its first check is the baseline
        monitoring.ensure_check_set(db, version.id)
    else:
        cs = db.get(CheckSet, recal.validation["check_set_id"])
        job = db.get(Job, recal.validation["job_id"])
        assert cs is not None and job is not None
        monitoring.make_current(db, cs, baseline_job=job)
    overridden = override.reason if override is not None and not verdict.passed else None
    if not repository.compare_and_set(
        db,
        recal,
        S.AWAITING_APPROVAL,
        state=S.ACTIVE,
        decided_by_id=actor.id,
        override_reason=overridden,
        finished_at=utcnow(),
    ):
        raise _conflict()
    supersede_others(db, version)
    audit.record(
        db,
        actor,
        "recalibration.approve",
        "recalibration",
        recal.id,
        version_id=version.id,
        passed=verdict.passed,
        verdict=verdict.summary,
        override_reason=overridden,
    )
    return version


def revalidate(db: Session, recal: Recalibration, actor: User) -> Job:
    """Measure the candidate again at the validation targets (the device at home): a new
    validation check, judged against the levels then (the earlier verdicts stay recorded).
    What approving under changed levels needs; also after a disturbed validation."""
    if recal.state != S.AWAITING_APPROVAL:
        raise ProblemError(
            409,
            f"the recalibration is {recal.state}; only one awaiting approval is validated again",
            field="path",
        )
    assert recal.validation is not None
    kind = uploaded_kind(recal)
    if kind is not None:
        noun = UPLOADED_WORDS[kind].session
        raise ProblemError(
            409,
            f"a {noun}'s candidate is validated on its held-out readings; upload a new {noun} "
            "to judge it again",
            field="path",
        )
    cs = db.get(CheckSet, recal.validation["check_set_id"])
    assert cs is not None
    robot = robots.get_robot(db, recal.robot_id)
    job = monitoring.make_check_job(
        db,
        robots.get_cell(db, recal.cell_id),
        robot,
        cs,
        JobPurpose.VALIDATION,
        recalibration_id=recal.id,
        created_by_id=actor.id,
    )
    kept = ("check_set_id", "targets_deg", "o3_mm", "residual_rms_mm", "n_readings")
    validation = {k: recal.validation[k] for k in kept if k in recal.validation}
    if not repository.compare_and_set(
        db,
        recal,
        S.AWAITING_APPROVAL,
        state=S.VALIDATING,
        validation={**validation, "job_id": job.id},
    ):
        raise _conflict()
    audit.record(
        db,
        actor,
        "recalibration.revalidate",
        "recalibration",
        recal.id,
        job_id=job.id,
        warning_mm=robot.warning_level_mm,
        alarm_mm=robot.alarm_level_mm,
    )
    return job


def supersede_others(db: Session, version: ParameterVersion) -> list[int]:
    """``version`` is the robot's active one now: its other active recalibrations are not."""
    return repository.supersede_active(db, version.robot_id, version.id)


# -- what the operator reads ----------------------------------------------------------------


def next_action(
    recal: Recalibration, verdict: gate.Verdict | None = None, changed: str | None = None
) -> str:
    """The operator's next step, in plain words (the API's ``next_action`` and the page).
    ``verdict``: the current validation's; ``changed``: why the robot's levels are no longer
    the ones it was judged on (:func:`app.robots.gate.levels_changed`)."""
    s, pos = recal.state, current_position(recal)
    rollback = recal.kind == "rollback"
    planning = "Planning the measurement configurations; nothing to do yet."
    if s == S.PLANNING and recal.step:
        planning = (
            f"Predicting the accuracy after batch {recal.step} and choosing the next "
            "configurations; nothing to do yet."
        )
    kind = uploaded_kind(recal)
    if s == S.AWAITING_APPROVAL:
        if kind is not None and verdict is not None and (changed or not verdict.passed):
            return _uploaded_decision(kind, changed)
        return _decision(verdict, changed, rollback)
    text = {
        S.PLANNING: planning,
        S.AWAITING_MOUNT: "The cell is stopped for the mount (stop flag set, robot idle). "
        f"Mount the device at position {pos}, then press Continue.",
        S.MEASURING: f"The robot is measuring at position {pos}; keep the cell clear "
        "(the robot must be idle).",
        S.SOLVING: _solving(recal, kind),
        S.VALIDATING: (
            "Leave the device at the home position: the robot runs the check targets of the "
            "version to roll back to (its fresh check)."
            if rollback
            else "Leave the device at the home position: the robot runs the validation check."
        ),
        S.ACTIVE: (
            "Done: the version rolled back to is active."
            if rollback
            else "Done: the new parameters are active."
        ),
        S.SUPERSEDED: "Done: these parameters were active; a later version replaced them.",
        S.REJECTED: f"Rejected ({recal.reason or 'no reason given'}): the previous "
        "parameters stay active.",
    }.get(s)
    return text or f"Ended ({s}): {recal.reason or 'no reason given'}."


def _solving(recal: Recalibration, kind: UploadedKind | None) -> str:
    """What the solve task is doing (a point-constraint session's takes a while: the
    setting is chosen by cross-validation first)."""
    if kind is None:
        return "Identifying the new parameters; nothing to do yet."
    plan = recal.plan or {}
    if kind == "constraints":
        return (
            f"Choosing the setting: {len(plan.get('settings') or [])} settings by joint-space "
            f"cross-validation on the kept readings ({plan.get('n_folds')} folds, "
            f"{len(plan.get('seeds') or [])} seeds), then identifying with the chosen one and "
            "scoring the held-out readings; nothing to do yet."
        )
    return (
        "Identifying the new parameters from the tracker session and scoring its held-out "
        "readings; nothing to do yet."
    )


def _uploaded_decision(kind: UploadedKind, changed: str | None) -> str:
    """An uploaded session's candidate that cannot be approved as judged: it is validated on
    the session's held-out readings, so judging it again is uploading the session again."""
    noun, held, _ = UPLOADED_WORDS[kind]
    if changed is not None:
        return (
            f"{changed[0].upper()}{changed[1:]}. A verdict stays as it was judged: upload the "
            f"{noun} again to judge a new candidate against the levels now, or reject this one."
        )
    return (
        f"The candidate FAILED on the {held} and cannot be approved: reject it and measure "
        f"again (a new {noun} or a recalibration), or an admin may override with a written "
        "reason."
    )


def _decision(verdict: gate.Verdict | None, changed: str | None, rollback: bool) -> str:
    """The next step of a recalibration (or rollback) awaiting approval."""
    what = "the rollback" if rollback else "the new parameters"
    if verdict is None:
        return f"Waiting for the verdict; then approve or reject {what}."
    if changed is not None:
        return (
            f"{changed[0].upper()}{changed[1:]}. A verdict stays as it was judged: validate "
            f"again to judge {what} against the levels now, or reject "
            f"{'it' if rollback else 'them'}."
        )
    if verdict.passed:
        return f"Review the verdict and the before/after accuracy, then approve or reject {what}."
    if rollback:
        return (
            "The version FAILED its fresh check: reject the rollback (the active version "
            "stays), check it again, or an admin may override with a written reason."
        )
    return (
        "The candidate FAILED its validation and cannot be approved: reject it and measure "
        "again (a new recalibration), validate again (if the validation was disturbed), or "
        "an admin may override with a written reason."
    )


def positions_progress(recal: Recalibration) -> dict[str, int]:
    """Positions done of positions planned (no query: for lists)."""
    order = list(recal.position_order or [])
    if is_adaptive(recal):  # batches: count the distinct positions
        done = len(set(order[: recal.step]))
        return {"positions_done": done, "positions_total": len(set(order))}
    return {"positions_done": min(recal.step, len(order)), "positions_total": len(order)}


def progress(
    db: Session, recal: Recalibration, readings: int | None = None
) -> RecalibrationProgress:
    """readings: the count when the caller has it (a list counts its page at once)."""
    plan = recal.plan or {}
    expected = sum(len(p["targets"]) for p in plan.get("positions", []))
    steps = plan.get("solve_steps") if recal.state == RecalibrationState.SOLVING else None
    return RecalibrationProgress(
        **positions_progress(recal),
        readings=repository.calibration_readings(db, recal.id) if readings is None else readings,
        readings_expected=expected,
        solve_steps_done=steps[0] if steps else None,
        solve_steps_total=steps[1] if steps else None,
    )


def verdicts_of(db: Session, recal: Recalibration) -> list[gate.Verdict]:
    """The recalibration's recorded verdicts, oldest first."""
    return gate.of_recalibrations(db, [recal.id])[recal.id]


def current_verdict(recal: Recalibration, verdicts: list[gate.Verdict]) -> gate.Verdict | None:
    """The verdict of its current validation (None while that one has not run): the latest
    recorded, unless a new validation is under way."""
    if not verdicts or recal.validation is None:
        return None
    last = verdicts[-1]
    return last if last.job_id is None or last.job_id == recal.validation.get("job_id") else None


def adaptive_of(recal: Recalibration) -> AdaptiveOut | None:
    """The adaptive policy's target, stop and predicted error batch by batch (None: fixed)."""
    if not is_adaptive(recal):
        return None
    doc = recal.plan or {}
    batches = doc.get("positions", [])
    history = [
        AdaptiveBatchOut(batch=i + 1, position=int(batches[i]["position"]), **h)
        for i, h in enumerate(doc.get("history", []))
    ]
    stopped = doc.get("stopped")
    target = float(doc["target_mm"])
    if stopped is None:
        outcome = None
    elif stopped["target_reached"]:
        outcome = (
            f"Stopped after {stopped['n_configurations']} configurations: the predicted mean "
            f"error {history[-1].predicted_mean_mm:.4f} mm reached the target {target:.4f} mm."
        )
    else:
        last = f" ({history[-1].predicted_mean_mm:.4f} mm predicted)" if history else ""
        outcome = (
            f"Stopped without reaching the target {target:.4f} mm{last}: {stopped['reason']}. "
            "The candidate is still validated and judged by the approval gate."
        )
    return AdaptiveOut(
        target_mm=target,
        target_source=doc["target_source"],
        budget=int(doc["budget"]),
        batches_planned=len(batches),
        configurations_planned=sum(len(b["targets"]) for b in batches),
        history=history,
        stopped=stopped is not None,
        stop_reason=None if stopped is None else stopped["reason"],
        target_reached=None if stopped is None else bool(stopped["target_reached"]),
        outcome=outcome,
    )


def describe(
    db: Session,
    recal: Recalibration,
    readings: int | None = None,
    verdicts: list[gate.Verdict] | None = None,
) -> RecalibrationOut:
    """The recalibration as the API and the job page show it. ``readings`` and ``verdicts``:
    when the caller has them (a list loads its page's at once)."""
    history = verdicts_of(db, recal) if verdicts is None else verdicts
    v = current_verdict(recal, history)
    robot = recal.robot
    changed = gate.levels_changed(v, robot) if v is not None else None
    candidate, previous = recal.candidate_version, recal.previous_version
    position = current_position(recal)
    waiting = (
        interlock.mount_waiting(db, recal, position) if recal.state == S.AWAITING_MOUNT else None
    )
    busy = recal.state in BUSY
    return RecalibrationOut(
        id=recal.id,
        kind="rollback" if recal.kind == "rollback" else "recalibration",
        source=uploaded_kind(recal) or "device",
        cell_id=recal.cell_id,
        robot_id=recal.robot_id,
        state=recal.state,
        n_configurations=recal.n_configurations,
        position_order=list(recal.position_order),
        step=recal.step,
        current_position=position,
        next_action=waiting or next_action(recal, v, changed),
        mount_waiting=waiting,
        busy=busy,
        busy_since=recal.state_since if busy else None,
        busy_for_s=max((utcnow() - recal.state_since).total_seconds(), 0.0) if busy else None,
        state_since=recal.state_since,
        progress=progress(db, recal, readings),
        session_id=recal.session_id,
        candidate_version_id=recal.candidate_version_id,
        candidate_version=candidate.version if candidate is not None else None,
        previous_version_id=recal.previous_version_id,
        previous_version=previous.version if previous is not None else None,
        validation=recal.validation,
        verdict=VerdictOut(**v.as_dict()) if v is not None else None,
        verdicts=[VerdictOut(**x.as_dict()) for x in history],
        ever_failed=any(x.levels_recorded and not x.passed for x in history),
        levels_changed=changed,
        warning_level_mm=robot.warning_level_mm,
        alarm_level_mm=robot.alarm_level_mm,
        estimated_cell_time_min=(recal.plan or {}).get("estimated_cell_time_min"),
        learned_time=(recal.plan or {}).get("learned_time"),
        policy="adaptive" if is_adaptive(recal) else "fixed",
        adaptive=adaptive_of(recal),
        alarm_id=recal.alarm_id,
        reason=recal.reason,
        failure_reason=recal.reason if recal.state == S.FAILED else None,
        decided_by=repository.username(db, recal.decided_by_id),
        override_reason=recal.override_reason,
        created_at=recal.created_at,
        updated_at=recal.updated_at,
        finished_at=recal.finished_at,
    )
