"""Queries of the gateway routes."""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.models import IngestBatch, Job, Reading


def job_of_cell(db: Session, cell_id: int, job_id: int) -> Job | None:
    return db.scalar(select(Job).where(Job.id == job_id, Job.cell_id == cell_id))


def next_job(db: Session, cell_id: int) -> Job | None:
    """The job already handed out (a gateway that restarted gets it again), else the oldest
    pending one."""
    for state in ("running", "pending"):
        job = db.scalar(
            select(Job).where(Job.cell_id == cell_id, Job.state == state).order_by(Job.id).limit(1)
        )
        if job is not None:
            return job
    return None


def has_work(db: Session, cell_id: int) -> bool:
    return (
        db.scalar(
            select(func.count()).where(
                Job.cell_id == cell_id, Job.state.in_(("pending", "running"))
            )
        )
        or 0
    ) > 0


def batch(db: Session, cell_id: int, key: str) -> IngestBatch | None:
    return db.scalar(
        select(IngestBatch).where(
            IngestBatch.cell_id == cell_id, IngestBatch.idempotency_key == key
        )
    )


def n_readings(db: Session, job_id: int) -> int:
    return db.scalar(select(func.count()).where(Reading.job_id == job_id)) or 0


def read_target_ids(db: Session, job_id: int) -> set[int]:
    """The targets of a job that have their reading."""
    return set(
        db.scalars(
            select(Reading.target_id).where(
                Reading.job_id == job_id, Reading.target_id.is_not(None)
            )
        )
    )
