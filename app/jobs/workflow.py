"""The five-position recalibration workflow, a persisted state machine. Never commits.

    planning ──(plan task)──> awaiting_mount(p) ──(operator: confirm-mount p)──> measuring(p)
      ──(gateway completes p's job)──> awaiting_mount(next p) ... ──(last p)──> solving
      ──(solve task: identification, candidate version, validation targets)──> validating
      ──(gateway completes the validation check)──(validate task)──> awaiting_approval
      ──(operator: approve)──> active       (or reject -> rejected; cancel / failure -> ...)

The plan comes from the planner (DETMAX over the pool, ordered for cell time) with the home
position moved last, so the device ends where the checks run: the validation check measures
the new check targets there with the new parameters, and its readings become the new check
baseline on approval. Every state lives in the ``recalibrations`` row; the tasks (planning,
solving, validating) advance it with a compare-and-set on (state, attempt), so a task that
runs twice after a crash changes nothing the second time, and the recovery sweep can simply
re-enqueue whatever a state is waiting for.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.errors import ProblemError, not_found
from app.models import (
    Alarm,
    Cell,
    Job,
    JobTarget,
    ParameterVersion,
    Recalibration,
    Robot,
    User,
    utcnow,
)
from app.models.jobs import RECALIBRATION_FINAL
from app.queue import Queue, after_commit
from app.robots import service as robots
from app.sessions.service import new_gateway_session


def get(db: Session, recal_id: int) -> Recalibration:
    recal = db.get(Recalibration, recal_id)
    if recal is None:
        raise not_found(f"recalibration {recal_id}", "path.recalibration_id")
    return recal


def open_for_robot(db: Session, robot_id: int) -> Recalibration | None:
    return db.scalar(
        select(Recalibration).where(
            Recalibration.robot_id == robot_id, Recalibration.state.not_in(RECALIBRATION_FINAL)
        )
    )


def create(
    db: Session,
    queue: Queue | None,
    robot: Robot,
    n_configurations: int | None,
    actor: User | None,
    *,
    alarm_id: int | None = None,
) -> Recalibration:
    running = open_for_robot(db, robot.id)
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
    from app.robots.kinematics import best_T_base_W

    best_T_base_W(fixture, robots.active_version(db, robot.id))  # 409 if unknown
    ms = new_gateway_session(db, cell, "calibration", actor.id if actor else None)
    active = robots.active_version(db, robot.id)
    recal = Recalibration(
        cell_id=cell.id,
        robot_id=robot.id,
        state="planning",
        n_configurations=n_configurations or robot.recalibration_n,
        session_id=ms.id,
        previous_version_id=active.id if active else None,
        alarm_id=alarm_id,
        created_by_id=actor.id if actor else None,
    )
    db.add(recal)
    db.flush()
    after_commit(db, queue, "jobs.plan_recalibration", recal.id)
    return recal


def _advance(db: Session, recal: Recalibration, expect: str, **values: Any) -> bool:
    """Compare-and-set: move from ``expect`` (at this attempt) to the new values."""
    res = db.execute(
        update(Recalibration)
        .where(
            Recalibration.id == recal.id,
            Recalibration.state == expect,
            Recalibration.attempt == recal.attempt,
        )
        .values(attempt=recal.attempt + 1, updated_at=utcnow(), **values)
        .execution_options(synchronize_session=False)
    )
    db.expire(recal)
    return bool(res.rowcount)  # type: ignore[attr-defined]


def fail(db: Session, recal: Recalibration, expect: str, reason: str) -> bool:
    return _advance(db, recal, expect, state="failed", reason=reason, finished_at=utcnow())


def plan_order(plan: dict[str, Any], home: int) -> list[int]:
    """The plan's mounting order with the home position last (the device stays for checks)."""
    order = [int(p["position"]) for p in plan["positions"]]
    return [p for p in order if p != home] + ([home] if home in order else [])


def next_action(recal: Recalibration) -> str:
    """The operator's next step, in plain words."""
    s = recal.state
    if s == "planning":
        return "Planning the measurement configurations; nothing to do yet."
    if s == "awaiting_mount":
        p = recal.position_order[recal.step]
        return f"Mount the device at position {p}, then press Continue."
    if s == "measuring":
        p = recal.position_order[recal.step]
        return f"The robot is measuring at position {p}; wait for it (the cell must be idle)."
    if s == "solving":
        return "Identifying the new parameters; nothing to do yet."
    if s == "validating":
        return "Leave the device at the home position: the robot runs the validation check."
    if s == "awaiting_approval":
        return "Review the before/after accuracy, then approve or reject the new parameters."
    if s == "active":
        return "Done: the new parameters are active."
    return f"Ended ({s}): {recal.reason or 'no reason given'}."


def confirm_mount(db: Session, recal: Recalibration, position: int, actor: User | None) -> Job:
    """The operator mounted the device at ``position``: hand its targets to the gateway."""
    if recal.state != "awaiting_mount":
        raise ProblemError(
            409, f"the recalibration is {recal.state}, not awaiting a mount", field="path"
        )
    expected = int(recal.position_order[recal.step])
    if position != expected:
        raise ProblemError(
            409,
            f"mount the device at position {expected} (step {recal.step + 1} of "
            f"{len(recal.position_order)}), not {position}",
            field="body.position",
        )
    assert recal.plan is not None
    targets = next(p["targets"] for p in recal.plan["positions"] if p["position"] == position)
    job = Job(
        cell_id=recal.cell_id,
        robot_id=recal.robot_id,
        kind="calibration",
        purpose="calibration",
        state="pending",
        position=position,
        session_id=recal.session_id,
        recalibration_id=recal.id,
        created_by_id=actor.id if actor else None,
    )
    db.add(job)
    db.flush()
    db.add_all(
        JobTarget(job_id=job.id, seq=i, position=position, joints_deg=t["joints_deg"])
        for i, t in enumerate(targets)
    )
    if not _advance(db, recal, "awaiting_mount", state="measuring"):
        raise ProblemError(409, "the recalibration changed meanwhile; reload", field="path")
    return job


def on_job_completed(db: Session, queue: Queue | None, job: Job) -> None:
    """The gateway completed a job of a recalibration (a position, or the validation)."""
    if job.recalibration_id is None:
        return
    recal = get(db, job.recalibration_id)
    if job.purpose == "validation":
        if recal.state == "validating":
            after_commit(db, queue, "jobs.validate_recalibration", recal.id)
        return
    if recal.state != "measuring" or recal.position_order[recal.step] != job.position:
        return
    step = recal.step + 1
    if step < len(recal.position_order):
        _advance(db, recal, "measuring", state="awaiting_mount", step=step)
    elif _advance(db, recal, "measuring", state="solving", step=step):
        after_commit(db, queue, "jobs.solve_recalibration", recal.id)


def on_job_failed(db: Session, job: Job, reason: str) -> None:
    """A position's job failed at the gateway: ask for that mount again (the reason kept)."""
    if job.recalibration_id is None:
        return
    recal = get(db, job.recalibration_id)
    if recal.state == "measuring":
        _advance(
            db, recal, "measuring", state="awaiting_mount", reason=f"position failed: {reason}"
        )
    elif recal.state == "validating":
        fail(db, recal, "validating", f"the validation check failed at the gateway: {reason}")


def _cancel_jobs(db: Session, recal: Recalibration) -> None:
    db.execute(
        update(Job)
        .where(Job.recalibration_id == recal.id, Job.state.in_(("pending", "running")))
        .values(state="cancelled", finished_at=utcnow())
        .execution_options(synchronize_session=False)
    )


def cancel(db: Session, recal: Recalibration, actor: User | None, reason: str) -> Recalibration:
    if recal.state in RECALIBRATION_FINAL:
        raise ProblemError(409, f"the recalibration is {recal.state} already", field="path")
    _cancel_jobs(db, recal)
    if recal.candidate_version_id:
        v = db.get(ParameterVersion, recal.candidate_version_id)
        if v is not None and v.status == "candidate":
            v.status = "rejected"
    if not _advance(db, recal, recal.state, state="cancelled", reason=reason, finished_at=utcnow()):
        raise ProblemError(409, "the recalibration changed meanwhile; reload", field="path")
    if actor is not None:
        from app import audit

        audit.record(db, actor, "recalibration.cancel", "recalibration", recal.id, reason=reason)
    return recal


def reject(db: Session, recal: Recalibration, actor: User, reason: str) -> Recalibration:
    if recal.state != "awaiting_approval":
        raise ProblemError(409, f"the recalibration is {recal.state}", field="path")
    if recal.candidate_version_id:
        robots.reject(db, robots.get_version(db, recal.candidate_version_id), actor)
    _advance(
        db,
        recal,
        "awaiting_approval",
        state="rejected",
        reason=reason,
        decided_by_id=actor.id,
        finished_at=utcnow(),
    )
    return recal


def approve(db: Session, recal: Recalibration, actor: User) -> Recalibration:
    """Activate the candidate; the validation readings become the new check baseline; the
    robot alarms this recalibration answers are cleared by the approver."""
    from app.alarms import service as alarms
    from app.monitoring.service import install_check_set, job_readings

    if recal.state != "awaiting_approval":
        raise ProblemError(409, f"the recalibration is {recal.state}", field="path")
    assert recal.candidate_version_id is not None and recal.validation is not None
    version = robots.get_version(db, recal.candidate_version_id)
    robots.activate(db, version, actor)
    robot = robots.get_robot(db, recal.robot_id)
    job = db.get(Job, recal.validation["job_id"])
    assert job is not None
    q, d = job_readings(db, job)
    install_check_set(
        db,
        robot,
        version,
        recal.validation["targets_deg"],
        position=int(job.position or 1),
        o3_mm=recal.validation.get("o3_mm"),
        baseline={"joints_deg": q.tolist(), "displacement_mm": d.tolist()},
        baseline_job_id=job.id,
    )
    alarms.reset_robot_conditions(db, robot.id)
    for alarm in db.scalars(
        select(Alarm).where(
            Alarm.robot_id == robot.id,
            Alarm.kind == "robot",
            Alarm.state.in_(alarms.OPEN_STATES),
        )
    ).all():
        alarm.state, alarm.cleared_at, alarm.cleared_by_id = "cleared", utcnow(), actor.id
        alarms.comment(db, alarm, actor, f"cleared by approving recalibration {recal.id}")
    alarms.refresh_cell(db, recal.cell_id)
    _advance(
        db,
        recal,
        "awaiting_approval",
        state="active",
        decided_by_id=actor.id,
        finished_at=utcnow(),
    )
    from app import audit

    audit.record(
        db, actor, "recalibration.approve", "recalibration", recal.id, version_id=version.id
    )
    return recal


def progress(db: Session, recal: Recalibration) -> dict[str, Any]:
    from sqlalchemy import func

    from app.models import Reading

    readings = (
        db.scalar(
            select(func.count())
            .select_from(Reading)
            .join(Job, Job.id == Reading.job_id)
            .where(Job.recalibration_id == recal.id, Job.purpose == "calibration")
        )
        or 0
    )
    expected = sum(len(p["targets"]) for p in recal.plan["positions"]) if recal.plan else 0
    return {
        "positions_done": min(recal.step, len(recal.position_order)),
        "positions_total": len(recal.position_order),
        "readings": int(readings),
        "readings_expected": expected,
    }


def model_errors_mm(version: ParameterVersion, home_W_mm: Any, q_deg: Any, d_mm: Any) -> Any:
    """|T_W_base f(q_i) - (P_home + d_i)| per reading: the version's absolute TCP error at
    the validation targets (mm), in the version's own identified device frame."""
    from app.robots.kinematics import check_model
    from multical.kinematics.mdh import fk_tcp

    model = check_model(version)
    T = np.asarray(model.T_base_W)
    tcp_W = (fk_tcp(np.asarray(model.tcp_mdh), np.deg2rad(q_deg)) - T[:3, 3]) @ T[:3, :3]
    return np.linalg.norm(tcp_W - (np.asarray(home_W_mm) + np.asarray(d_mm)), axis=1)


def cell_of(db: Session, recal: Recalibration) -> Cell:
    return robots.get_cell(db, recal.cell_id)
