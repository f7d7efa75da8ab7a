"""Queries of the gateway routes."""

from __future__ import annotations

import datetime as dt

from sqlalchemy import case, exists, func, select, update
from sqlalchemy.engine import Row
from sqlalchemy.orm import Session

from app.models import Cell, IngestBatch, Job, Reading
from app.models.monitoring import Level
from app.models.robots import RobotState


def job_of_cell(db: Session, cell_id: int, job_id: int) -> Job | None:
    return db.scalar(select(Job).where(Job.id == job_id, Job.cell_id == cell_id))


def next_job(db: Session, cell_id: int) -> Job | None:
    """The job already handed out (a gateway that restarted gets it again), else the oldest
    pending one: one query."""
    return db.scalar(
        select(Job)
        .where(Job.cell_id == cell_id, Job.state.in_(("running", "pending")))
        .order_by(case((Job.state == "running", 0), else_=1), Job.id)
        .limit(1)
    )


_PENDING = (
    exists()
    .where(Job.cell_id == Cell.id, Job.state.in_(("pending", "running")))
    .label("job_pending")
)


def status_row(
    db: Session, cell_id: int
) -> Row[int, bool, Level, RobotState, dt.datetime | None, bool] | None:
    """What the status answer needs of a cell, and whether it has work, in one query and no
    ORM object (the hot path: every heartbeat answers with it)."""
    return db.execute(
        select(
            Cell.id,
            Cell.stop_flag,
            Cell.alarm_level,
            Cell.robot_state,
            Cell.last_heartbeat_at,
            _PENDING,
        ).where(Cell.id == cell_id)
    ).first()


def record_heartbeat(db: Session, cell_id: int, state: RobotState, at: dt.datetime) -> bool:
    """The cell's reported state and its time, by one UPDATE; False if there is no such cell."""
    result = db.execute(
        update(Cell)
        .where(Cell.id == cell_id)
        .values(robot_state=state, last_heartbeat_at=at)
        .execution_options(synchronize_session=False)
    )
    return bool(getattr(result, "rowcount", 0))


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
