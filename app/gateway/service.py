"""The gateway's side of jobs. Never commits.

Idempotent ingest: the batch row (unique per cell and Idempotency-Key) is inserted in a
savepoint before the readings. A retry finds it and answers what the first post stored; a
concurrent twin either sees it (SQLite: writers are serialised by BEGIN IMMEDIATE) or blocks
on the unique index until the first commits and then fails the insert (PostgreSQL), after
which it reads the winner's row and answers the same.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
from typing import Any, Protocol

from sqlalchemy import insert
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.clock import measured_at_problem, wall_now
from app.errors import ProblemError, not_found
from app.gateway import repository
from app.gateway.schemas import CellStatus, IngestOut, JobOffer, ReadingIn, Target
from app.jobs.service import targets as job_targets
from app.models import Cell, IngestBatch, Job, JobTarget, Reading, Robot, utcnow
from app.models.jobs import GATEWAY_STATES, JobState
from app.models.robots import RobotState
from app.monitoring.service import due_check
from multical.measurement.readings import ReadingError, check_reading


class CellId(Protocol):
    """A cell, or the gateway's ``Caller``: what the job routes need of the cell (its id)."""

    @property
    def id(self) -> int: ...


def robot_state(cell: Cell, heartbeat_timeout_s: float) -> RobotState:
    """The last reported state, or ``unknown`` once the heartbeat is older than the timeout."""
    return reported_state(cell.robot_state, cell.last_heartbeat_at, heartbeat_timeout_s)


def reported_state(
    state: RobotState, last: dt.datetime | None, heartbeat_timeout_s: float
) -> RobotState:
    if last is None or (wall_now() - last).total_seconds() > heartbeat_timeout_s:
        return RobotState.UNKNOWN
    return state


def status(db: Session, cell_id: int, heartbeat_timeout_s: float) -> CellStatus | None:
    """The status answer (docs/gateway.md), or None if there is no such cell."""
    row = repository.status_row(db, cell_id)
    if row is None:
        return None
    return CellStatus(
        cell_id=row.id,
        stop_flag=row.stop_flag,
        alarm_level=row.alarm_level,
        robot_state=reported_state(row.robot_state, row.last_heartbeat_at, heartbeat_timeout_s),
        job_pending=bool(row.job_pending),
        server_time=utcnow(),
    )


def offer(db: Session, cell: Cell, heartbeat_timeout_s: float) -> JobOffer | None:
    """The job to run now: one already handed out, else the oldest pending, else a due check
    (made now: checks are handed out only while the robot is idle). Lists only the targets
    that have no reading yet, so a gateway that restarted mid-job resumes where it was."""
    if robot_state(cell, heartbeat_timeout_s) in (RobotState.BUSY, RobotState.FAULT):
        return None  # never hand work to a robot that is producing or faulted
    job = repository.next_job(db, cell.id) or due_check(db, cell)
    if job is None:
        return None
    if job.state == JobState.PENDING:
        job.state, job.dispatched_at = JobState.RUNNING, utcnow()
    done = repository.read_target_ids(db, job.id)
    targets = [
        t
        for t in job_targets(db, job.id)
        if (job.position is None or t.position == job.position) and t.id not in done
    ]
    return JobOffer(
        job_id=job.id,
        kind=job.kind,
        position=job.position,
        targets=[
            Target(
                target_id=t.id,
                joints_deg=t.joints_deg,
                via_joints_deg=t.via_joints_deg or [],
                approach_joints_deg=t.approach_joints_deg,
            )
            for t in targets
        ],
    )


def own_job(db: Session, cell: CellId, job_id: int) -> Job:
    job = repository.job_of_cell(db, cell.id, job_id)
    if job is None:
        raise not_found(f"job {job_id} of this cell", "path.job_id")
    return job


def _digest(readings: list[ReadingIn]) -> str:
    canonical = json.dumps([r.model_dump(mode="json") for r in readings], sort_keys=True)
    return hashlib.sha256(canonical.encode()).hexdigest()


def _replay(batch: IngestBatch, job_id: int, digest: str) -> IngestOut:
    if batch.job_id != job_id:
        raise ProblemError(
            422,
            f"this Idempotency-Key was used for job {batch.job_id}; use a new key per batch",
            field="header.Idempotency-Key",
        )
    if batch.request_sha256 != digest:
        raise ProblemError(
            422,
            "this Idempotency-Key was used with a different body; use a new key per batch",
            field="header.Idempotency-Key",
        )
    return IngestOut(**{**batch.response, "replayed": True})


def ingest(
    db: Session, cell: CellId, job_id: int, key: str, readings: list[ReadingIn]
) -> IngestOut:
    """Store a batch once (module docstring): a retry or a concurrent twin of the same key and
    body answers what the first stored; a checked batch claims its key, then stores."""
    job = own_job(db, cell, job_id)
    digest = _digest(readings)
    seen = repository.batch(db, cell.id, key)
    if seen is not None:
        return _replay(seen, job.id, digest)
    if job.state != JobState.RUNNING:
        raise ProblemError(
            409,
            f"the job is {job.state}; readings are taken while it is running (poll next-job first)",
            field="path.job_id",
        )
    targets = {t.id: t for t in job_targets(db, job.id)}
    try:
        _check_batch(db, job, targets, readings)
    except ProblemError as problem:
        # a concurrent twin of this key may have committed since the lookup above (PostgreSQL,
        # read committed): its readings are why the targets look taken; answer what it stored
        twin = repository.batch(db, cell.id, key) if problem.status == 409 else None
        if twin is None:
            raise
        return _replay(twin, job.id, digest)
    batch = IngestBatch(
        cell_id=cell.id,
        job_id=job.id,
        idempotency_key=key,
        request_sha256=digest,
        n_readings=len(readings),
        response={},
    )
    winner = _claim(db, batch)
    if winner is not None:
        return _replay(winner, job.id, digest)
    ids = _store(db, job, batch, targets, readings)
    out = IngestOut(
        job_id=job.id,
        idempotency_key=key,
        batch_id=batch.id,
        stored=len(ids),
        reading_ids=ids,
        target_ids=[r.target_id for r in readings],
        replayed=False,
    )
    batch.response = out.model_dump(mode="json")
    return out


def _check_batch(
    db: Session, job: Job, targets: dict[int, JobTarget], readings: list[ReadingIn]
) -> None:
    """Every reading is of a target of the job still without one, once in the batch, and
    holds what a reading may (multical.measurement.readings: what session files are held to)."""
    robot = db.get(Robot, job.robot_id)
    n_joints = len(robot.nominal_mdh) if robot else 0
    done = repository.read_target_ids(db, job.id)
    in_batch: set[int] = set()
    now = utcnow()
    for i, r in enumerate(readings):
        late = measured_at_problem(r.measured_at, now)
        if late is not None:
            raise ProblemError(422, late, field=f"body[{i}].measured_at")
        if r.target_id not in targets:
            raise ProblemError(
                422, f"{r.target_id} is not a target of job {job.id}", field=f"body[{i}].target_id"
            )
        if r.target_id in done:
            raise ProblemError(
                409,
                f"target {r.target_id} of job {job.id} has its reading already "
                "(retry a lost answer with the same Idempotency-Key)",
                field=f"body[{i}].target_id",
            )
        if r.target_id in in_batch:
            raise ProblemError(
                422,
                f"target {r.target_id} appears twice in this batch",
                field=f"body[{i}].target_id",
            )
        in_batch.add(r.target_id)
        try:
            check_reading(r.joints_deg, r.displacement_mm, n_joints, f"body[{i}]")
        except ReadingError as exc:
            raise ProblemError(422, exc.reason, field=exc.field) from None


def _claim(db: Session, batch: IngestBatch) -> IngestBatch | None:
    """Insert the batch row in a savepoint; None when it is ours, else the row of the post
    that holds the key (a concurrent twin that committed first: PostgreSQL's unique index)."""
    try:
        with db.begin_nested():
            db.add(batch)
            db.flush()
    except IntegrityError:
        winner = repository.batch(db, batch.cell_id, batch.idempotency_key)
        if winner is None:  # pragma: no cover - the unique violation names this row
            raise
        return winner
    return None


def _store(
    db: Session,
    job: Job,
    batch: IngestBatch,
    targets: dict[int, JobTarget],
    readings: list[ReadingIn],
) -> list[int]:
    """The readings' rows in one insert (in a savepoint); their ids in the batch's order."""
    rows: list[dict[str, Any]] = [
        {
            "session_id": job.session_id,
            "job_id": job.id,
            "target_id": r.target_id,
            "batch_id": batch.id,
            "position": targets[r.target_id].position,
            "joints_deg": r.joints_deg,
            "displacement_mm": r.displacement_mm,
            "measured_at": r.measured_at,
        }
        for r in readings
    ]
    if not rows:
        return []
    try:
        with db.begin_nested():
            result = db.execute(
                insert(Reading).returning(Reading.id, sort_by_parameter_order=True), rows
            )
            return [row[0] for row in result]
    except IntegrityError:  # another batch (another key) stored one of these targets
        raise ProblemError(
            409,
            f"a target of this batch got its reading from another batch of job {job.id} "
            "meanwhile; poll next-job for the targets still to measure",
            field="body",
        ) from None


def complete(db: Session, cell: CellId, job_id: int) -> Job:
    """Every target must have its reading. What follows (a check's evaluation, a
    recalibration's next step) is app.reactions.job_completed, called by the route."""
    job = own_job(db, cell, job_id)
    if job.state == JobState.COMPLETED:
        return job  # a retried complete
    if job.state != JobState.RUNNING:
        raise ProblemError(409, f"the job is {job.state}, not running", field="path.job_id")
    missing = len(job_targets(db, job.id)) - len(repository.read_target_ids(db, job.id))
    if missing > 0:
        raise ProblemError(
            409,
            f"{missing} target(s) have no reading yet; post them, or fail the job with a reason",
            field="path.job_id",
        )
    job.state, job.finished_at = JobState.COMPLETED, utcnow()
    db.flush()
    return job


def fail(db: Session, cell: CellId, job_id: int, reason: str) -> Job:
    """The gateway gave up on the job (app.reactions.job_failed follows, from the route)."""
    job = own_job(db, cell, job_id)
    if job.state == JobState.FAILED:
        return job
    if job.state not in GATEWAY_STATES:
        raise ProblemError(409, f"the job is {job.state} already", field="path.job_id")
    job.state, job.finished_at, job.failure_reason = JobState.FAILED, utcnow(), reason
    db.flush()
    return job


def heartbeat(db: Session, cell_id: int, state: str) -> bool:
    """False if there is no such cell."""
    # liveness in real seconds (app.clock): a heartbeat's age is about the connection
    return repository.record_heartbeat(db, cell_id, RobotState(state), wall_now())
