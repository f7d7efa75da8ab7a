"""Reads and compare-and-set writes of the ``recalibrations`` rows. Never commits."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import Select, func, select, update
from sqlalchemy.engine import CursorResult
from sqlalchemy.orm import Session, joinedload

from app.alarms import service as alarms
from app.errors import not_found
from app.models import (
    CheckResult,
    CheckSet,
    Job,
    ParameterVersion,
    Reading,
    Recalibration,
    RecordedVerdict,
    User,
    utcnow,
)
from app.models.jobs import (
    GATEWAY_STATES,
    RECALIBRATION_FINAL,
    JobPurpose,
    JobState,
    RecalibrationState,
)


def get(db: Session, recal_id: int, *, for_update: bool = False) -> Recalibration:
    recal = db.get(Recalibration, recal_id, with_for_update=for_update)
    if recal is None:
        raise not_found(f"recalibration {recal_id}", "path.recalibration_id")
    return recal


def find(db: Session, recal_id: int, *, for_update: bool = False) -> Recalibration | None:
    return db.get(Recalibration, recal_id, with_for_update=for_update)


def still_solving(db: Session, recal_id: int, attempt: int) -> Recalibration | None:
    """The recalibration, locked, if it is still solving at ``attempt`` (None: a duplicate
    solve's store, or the row moved on). Locked: a duplicate solve (re-enqueued by the
    recovery sweep while this one ran) that read the row first would otherwise add a second
    candidate before its compare-and-set fails (PostgreSQL; SQLite's BEGIN IMMEDIATE
    serialises anyway)."""
    recal = find(db, recal_id, for_update=True)
    if recal is None or recal.attempt != attempt or recal.state != RecalibrationState.SOLVING:
        return None
    return recal


def record_solve_progress(db: Session, recal_id: int, done: int, total: int) -> None:
    """A solve's steps so far (``plan["solve_steps"]``: [done, total]) while it is solving;
    another state (cancelled meanwhile) is left alone."""
    recal = find(db, recal_id, for_update=True)
    if recal is not None and recal.state == RecalibrationState.SOLVING:
        recal.plan = {**(recal.plan or {}), "solve_steps": [done, total]}


def of_session(db: Session, session_id: int) -> Recalibration | None:
    """The recalibration whose measurements are the session (its latest)."""
    return db.scalar(
        select(Recalibration)
        .where(Recalibration.session_id == session_id)
        .order_by(Recalibration.id.desc())
        .limit(1)
    )


def open_for_robot(db: Session, robot_id: int) -> Recalibration | None:
    return db.scalar(
        select(Recalibration).where(
            Recalibration.robot_id == robot_id, Recalibration.state.not_in(RECALIBRATION_FINAL)
        )
    )


def awaiting_mount_of_cell(db: Session, cell_id: int) -> Recalibration | None:
    """The cell's recalibration waiting for a mount, if one does."""
    return db.scalar(
        select(Recalibration)
        .where(
            Recalibration.cell_id == cell_id,
            Recalibration.state == RecalibrationState.AWAITING_MOUNT,
        )
        .order_by(Recalibration.id)
        .limit(1)
    )


def listing(robot_id: int | None, state: RecalibrationState | None) -> Select[Any]:
    # describe() reads the robot (its levels), who decided and the versions' numbers: loaded
    # with the page (the verdicts in one more statement: app.robots.gate.of_recalibrations)
    stmt = (
        select(Recalibration)
        .options(
            joinedload(Recalibration.robot),
            joinedload(Recalibration.decided_by),
            joinedload(Recalibration.candidate_version),
            joinedload(Recalibration.previous_version),
        )
        .order_by(Recalibration.id.desc())
    )
    if robot_id is not None:
        stmt = stmt.where(Recalibration.robot_id == robot_id)
    if state is not None:
        stmt = stmt.where(Recalibration.state == state)
    return stmt


def compare_and_set(
    db: Session, recal: Recalibration, expect: RecalibrationState, **values: Any
) -> bool:
    """Move ``recal`` from ``expect`` (at its current attempt) to ``values``; False when
    another transaction moved it first (a duplicate task, a second click). A new ``state``
    stamps ``state_since`` (:func:`stamped`)."""
    cell_id = recal.cell_id
    res = db.execute(
        update(Recalibration)
        .where(
            Recalibration.id == recal.id,
            Recalibration.state == expect,
            Recalibration.attempt == recal.attempt,
        )
        .values(**stamped(values, recal.attempt + 1))
        .execution_options(synchronize_session=False)
    )
    db.expire(recal)
    assert isinstance(res, CursorResult)
    moved = bool(res.rowcount)
    if moved and "state" in values:  # the cell's stop flag follows the recalibration
        alarms.refresh_cell(db, cell_id)
    return moved


def stamped(values: dict[str, Any], attempt: Any = Recalibration.attempt + 1) -> dict[str, Any]:
    """The columns of a write of recalibrations: ``values``, the attempt bumped, ``updated_at``
    now, and when ``values`` set a state, ``state_since`` now: the one place a state change
    stamps the time it happened (the job page's timer counts from it)."""
    now = utcnow()
    out = {**values, "attempt": attempt, "updated_at": now}
    if "state" in values:
        out["state_since"] = now
    return out


def cancel_open_jobs(db: Session, recal_id: int) -> None:
    db.execute(
        update(Job)
        .where(Job.recalibration_id == recal_id, Job.state.in_(GATEWAY_STATES))
        .values(state=JobState.CANCELLED, finished_at=utcnow())
        .execution_options(synchronize_session=False)
    )


def open_job_of_cell(db: Session, cell_id: int) -> Job | None:
    """The cell's first job the gateway may still work on."""
    return db.scalar(
        select(Job)
        .where(Job.cell_id == cell_id, Job.state.in_(GATEWAY_STATES))
        .order_by(Job.id)
        .limit(1)
    )


def calibration_readings(db: Session, recal_id: int) -> int:
    return calibration_readings_of(db, [recal_id])[recal_id]


def calibration_readings_of(db: Session, recal_ids: list[int]) -> dict[int, int]:
    """The position measurements' readings of each recalibration, in one statement."""
    counts = db.execute(
        select(Job.recalibration_id, func.count())
        .select_from(Reading)
        .join(Job, Job.id == Reading.job_id)
        .where(Job.recalibration_id.in_(recal_ids), Job.purpose == JobPurpose.CALIBRATION)
        .group_by(Job.recalibration_id)
    )
    return {**dict.fromkeys(recal_ids, 0), **{rid: int(n) for rid, n in counts if rid}}


def supersede_active(db: Session, robot_id: int, keep_version_id: int) -> list[int]:
    """Active recalibrations of the robot whose version is not ``keep_version_id`` become
    superseded; returns their ids."""
    ids = list(
        db.scalars(
            select(Recalibration.id).where(
                Recalibration.robot_id == robot_id,
                Recalibration.state == RecalibrationState.ACTIVE,
                (Recalibration.candidate_version_id.is_(None))
                | (Recalibration.candidate_version_id != keep_version_id),
            )
        )
    )
    if ids:
        db.execute(
            update(Recalibration)
            .where(Recalibration.id.in_(ids))
            .values(**stamped({"state": RecalibrationState.SUPERSEDED}))
            .execution_options(synchronize_session=False)
        )
    return ids


def of_candidate(db: Session, version_id: int) -> Recalibration | None:
    return db.scalar(
        select(Recalibration)
        .where(Recalibration.candidate_version_id == version_id)
        .order_by(Recalibration.id.desc())
        .limit(1)
    )


def username(db: Session, user_id: int | None) -> str | None:
    if user_id is None:
        return None
    user = db.get(User, user_id)
    return user.username if user else None


def calibration_reading_times(
    db: Session, cell_id: int, max_jobs: int = 20
) -> list[list[dt.datetime]]:
    """The cell's latest completed calibration jobs (at most ``max_jobs``): each one's readings'
    ``measured_at`` (the cell's clock), in measuring order. Two statements."""
    job_ids = list(
        db.scalars(
            select(Job.id)
            .where(
                Job.cell_id == cell_id,
                Job.purpose == JobPurpose.CALIBRATION,
                Job.state == JobState.COMPLETED,
            )
            .order_by(Job.id.desc())
            .limit(max_jobs)
        )
    )
    if not job_ids:
        return []
    rows = db.execute(
        select(Reading.job_id, Reading.measured_at)
        .where(Reading.job_id.in_(job_ids), Reading.measured_at.is_not(None))
        .order_by(Reading.job_id, Reading.measured_at)
    )
    out: dict[int, list[dt.datetime]] = {}
    for job_id, at in rows:
        if at is not None and job_id is not None:
            out.setdefault(int(job_id), []).append(at)
    return list(out.values())


def checks_since(
    db: Session, robot_id: int, since: dt.datetime | None
) -> list[tuple[int, float, dt.datetime]]:
    """The robot's evaluated checks measured after ``since`` (all when None), oldest first:
    (the number of the version whose check set they ran, robot drift mm, measured_at)."""
    stmt = (
        select(ParameterVersion.version, CheckResult.robot_drift_mm, CheckResult.measured_at)
        .join(CheckSet, CheckSet.id == CheckResult.check_set_id)
        .join(ParameterVersion, ParameterVersion.id == CheckSet.parameter_version_id)
        .where(
            CheckResult.robot_id == robot_id,
            CheckResult.is_baseline.is_(False),
            CheckResult.robot_drift_mm.is_not(None),
        )
        .order_by(CheckResult.measured_at, CheckResult.id)
    )
    if since is not None:
        stmt = stmt.where(CheckResult.measured_at > since)
    return [(int(v), float(d or 0.0), at) for v, d, at in db.execute(stmt)]


def latest_check_set(db: Session, version_id: int) -> CheckSet | None:
    return db.scalar(
        select(CheckSet)
        .where(CheckSet.parameter_version_id == version_id)
        .order_by(CheckSet.id.desc())
        .limit(1)
    )


def open_rollback(db: Session, version_id: int) -> Recalibration | None:
    return db.scalar(
        select(Recalibration).where(
            Recalibration.kind == "rollback",
            Recalibration.candidate_version_id == version_id,
            Recalibration.state.not_in(RECALIBRATION_FINAL),
        )
    )


def latest_verdict(
    db: Session, version_id: int, excluding_recalibration_id: int | None = None
) -> RecordedVerdict | None:
    """The version's latest recorded verdict, leaving out one recalibration's."""
    stmt = select(RecordedVerdict).where(RecordedVerdict.version_id == version_id)
    if excluding_recalibration_id is not None:
        stmt = stmt.where(
            RecordedVerdict.recalibration_id.is_(None)
            | (RecordedVerdict.recalibration_id != excluding_recalibration_id)
        )
    return db.scalar(stmt.order_by(RecordedVerdict.id.desc()).limit(1))
