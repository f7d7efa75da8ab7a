"""Named tasks of the monitoring domain."""

from __future__ import annotations

import logging

from app.db import unit_of_work
from app.models import Job, ParameterVersion, Robot
from app.queue import TaskContext, task

log = logging.getLogger("multical.monitoring")


@task("monitoring.evaluate_check", retries=2, retry_delay_s=1.0)
def evaluate_check(ctx: TaskContext, job_id: int) -> None:
    """Evaluate a completed check job, then feed the alarm conditions (idempotent: one result
    per job)."""
    from app.alarms.service import apply_check
    from app.monitoring.service import evaluate_job

    with unit_of_work(ctx.database) as db:
        job = db.get(Job, job_id)
        if job is None or job.kind != "check" or job.state != "completed":
            return
        if job.purpose not in ("check", "baseline"):
            return
        result = evaluate_job(db, job, ctx.settings)
        if result is None or result.is_baseline:
            return
        robot = db.get(Robot, job.robot_id)
        assert robot is not None
        alarms = apply_check(db, ctx.queue, ctx.settings, robot, result)
        for alarm in alarms:
            if alarm.kind == "robot" and alarm.level == "alarm" and alarm.state == "raised":
                _propose_recalibration(db, ctx, robot, alarm.id)


def _propose_recalibration(db, ctx: TaskContext, robot: Robot, alarm_id: int) -> None:  # type: ignore[no-untyped-def]
    """An alarm-level robot alarm proposes a recalibration (it waits for the operator's mount)."""
    from app.errors import ProblemError
    from app.jobs import workflow

    if workflow.open_for_robot(db, robot.id) is not None:
        return
    try:
        with db.begin_nested():
            workflow.create(db, ctx.queue, robot, None, None, alarm_id=alarm_id)
    except ProblemError as exc:
        log.warning("robot %s: no recalibration proposed: %s", robot.id, exc.detail)


@task("monitoring.make_check_set", retries=1, retry_delay_s=2.0)
def make_check_set(ctx: TaskContext, version_id: int) -> None:
    """Check targets for a version activated outside a recalibration (rollback, upload); its
    first check becomes the baseline."""
    from app.monitoring.service import check_targets_deg, current_check_set, install_check_set
    from app.robots import service as robots

    with unit_of_work(ctx.database) as db:
        version = db.get(ParameterVersion, version_id)
        if version is None or version.status != "active":
            return
        cs = current_check_set(db, version.robot_id)
        if cs is not None and cs.parameter_version_id == version.id:
            return
        robot = db.get(Robot, version.robot_id)
        assert robot is not None
        targets, o3 = check_targets_deg(db, robot, version)
        fixture = robots.current_fixture(db, robot.cell_id)
        assert fixture is not None
        install_check_set(db, robot, version, targets, position=fixture.home_position, o3_mm=o3)
