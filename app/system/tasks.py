"""The recovery sweep: re-enqueue whatever a killed process left half done.

Runs at consumer start and every minute (``system.tick``, under a huey lock). Every task it
enqueues is idempotent, so enqueueing one that is in fact still running costs only time.
"""

from __future__ import annotations

import datetime as dt
import logging

from sqlalchemy import exists, select

from app.db import unit_of_work
from app.models import (
    CheckResult,
    CheckSet,
    Fixture,
    Job,
    Notification,
    ParameterVersion,
    Recalibration,
    Robot,
    Rod,
    utcnow,
)
from app.models.jobs import JobKind, JobPurpose, JobState, RecalibrationState
from app.queue import TaskContext, task

log = logging.getLogger("multical.recover")

WAITING = {
    RecalibrationState.PLANNING: "jobs.plan_recalibration",
    RecalibrationState.SOLVING: "jobs.solve_recalibration",
}


@task("system.recover", retries=0)
def recover(ctx: TaskContext, min_age_s: float = 0.0) -> dict[str, int]:
    cutoff = utcnow() - dt.timedelta(seconds=min_age_s)
    todo: list[tuple[str, int]] = []
    with unit_of_work(ctx.database) as db:
        for state, name in WAITING.items():
            ids = db.scalars(
                select(Recalibration.id).where(
                    Recalibration.state == state, Recalibration.updated_at <= cutoff
                )
            ).all()
            todo += [(name, i) for i in ids]
        validating = db.scalars(
            select(Recalibration.id)
            .join(Job, Job.recalibration_id == Recalibration.id)
            .where(
                Recalibration.state == RecalibrationState.VALIDATING,
                Job.purpose == JobPurpose.VALIDATION,
                Job.state == JobState.COMPLETED,
            )
        ).all()
        todo += [("jobs.validate_recalibration", i) for i in validating]
        unevaluated = db.scalars(
            select(Job.id)
            .outerjoin(CheckResult, CheckResult.job_id == Job.id)
            .where(
                Job.kind == JobKind.CHECK,
                Job.purpose.in_((JobPurpose.CHECK, JobPurpose.BASELINE)),
                Job.check_set_id.is_not(None),  # an operator's ad hoc check job has none
                Job.state == JobState.COMPLETED,
                CheckResult.id.is_(None),
            )
        ).all()
        todo += [("monitoring.evaluate_check", i) for i in unevaluated]
        # an active version without any check set: its make_check_set died with a worker
        # (a recalibration's candidate gets its check set before approval, so it never shows
        # here); only where the cell has what the targets need, a current rod and fixture
        without_checks = db.scalars(
            select(ParameterVersion.id)
            .join(Robot, Robot.id == ParameterVersion.robot_id)
            .where(
                ParameterVersion.status == "active",
                ParameterVersion.activated_at <= cutoff,
                ~exists().where(CheckSet.parameter_version_id == ParameterVersion.id),
                exists().where(Rod.cell_id == Robot.cell_id, Rod.is_current),
                exists().where(Fixture.cell_id == Robot.cell_id, Fixture.is_current),
            )
        ).all()
        todo += [("monitoring.make_check_set", i) for i in without_checks]
        pending = db.scalars(
            select(Notification.id).where(
                Notification.state == "pending", Notification.created_at <= cutoff
            )
        ).all()
        todo += [("alarms.deliver", i) for i in pending]
    for name, arg in todo:
        ctx.queue.enqueue(name, arg)
    counts: dict[str, int] = {}
    for name, _ in todo:
        counts[name] = counts.get(name, 0) + 1
    if todo:
        log.info("recovery: re-enqueued %d task(s): %s", len(todo), counts)
    return counts
