"""Named tasks of the recalibration workflow: planning, solving, validating.

Each reads what it needs in one transaction, computes outside any transaction (planning and
identification take seconds), and advances the state in a second one with a compare-and-set,
so a duplicate run is harmless.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from app.db import unit_of_work
from app.jobs import workflow
from app.models import Job, ParameterVersion, Recalibration, Robot
from app.queue import TaskContext, task
from app.robots import kinematics
from app.robots import service as robots

log = logging.getLogger("multical.jobs")

MIN_PER_POSITION = 2
"""Every mounting position gets at least this many configurations (the workflow mounts the
device at all five; DETMAX alone may leave one out)."""


def _reason(exc: Exception) -> str:
    from multical.measurement.errors import InputError

    if isinstance(exc, InputError):
        return f"{exc.field}: {exc.reason}" if exc.field else exc.reason
    return f"{type(exc).__name__}: {exc}"


@task("jobs.plan_recalibration", retries=1, retry_delay_s=2.0)
def plan_recalibration(ctx: TaskContext, recal_id: int) -> None:
    from multical.planning.plan import make_plan

    with unit_of_work(ctx.database) as db:
        recal = db.get(Recalibration, recal_id)
        if recal is None or recal.state != "planning":
            return
        attempt = recal.attempt
        robot = db.get(Robot, recal.robot_id)
        assert robot is not None
        rod = robots.current_rod(db, robot.cell_id)
        fixture = robots.current_fixture(db, robot.cell_id)
        active = robots.active_version(db, robot.id)
        try:
            if rod is None or fixture is None:
                raise ValueError("the cell needs a current rod and fixture")
            lib_robot = kinematics.library_robot(robot, active.mdh if active else None)
            lib_rod = kinematics.library_rod(rod)
            cell = kinematics.planning_cell(fixture, kinematics.best_T_base_W(fixture, active))
            home, n = fixture.home_position, recal.n_configurations
        except Exception as exc:
            workflow.fail(db, recal, "planning", f"cannot plan: {_reason(exc)}")
            return
    try:
        plan = make_plan(
            lib_robot, lib_rod, cell, n, seed=recal_id, min_per_position=MIN_PER_POSITION
        ).to_dict()
    except Exception as exc:  # an infeasible cell: fail with the reason, don't retry
        with unit_of_work(ctx.database) as db:
            recal = db.get(Recalibration, recal_id)
            if recal is not None and recal.attempt == attempt:
                workflow.fail(db, recal, "planning", f"planning failed: {_reason(exc)}")
        return
    with unit_of_work(ctx.database) as db:
        recal = db.get(Recalibration, recal_id)
        if recal is None or recal.attempt != attempt:
            return
        order = workflow.plan_order(plan, home)
        workflow._advance(
            db, recal, "planning", state="awaiting_mount", plan=plan, position_order=order, step=0
        )


@task("jobs.solve_recalibration", retries=1, retry_delay_s=2.0)
def solve_recalibration(ctx: TaskContext, recal_id: int) -> None:
    """Identify from all positions' readings; a candidate version; the validation check."""
    from app.monitoring.service import check_targets_deg
    from app.robots.schemas import ParameterVersionCreate
    from app.sessions.service import export
    from multical.identify.calibrate import calibrate

    with unit_of_work(ctx.database) as db:
        recal = db.get(Recalibration, recal_id)
        if recal is None or recal.state != "solving":
            return
        attempt = recal.attempt
        from app.models import MeasurementSession

        ms = db.get(MeasurementSession, recal.session_id)
        assert ms is not None
        doc = export(db, ms)
    try:
        result = calibrate(doc)
        result_doc = result.to_dict()
    except Exception as exc:
        with unit_of_work(ctx.database) as db:
            recal = db.get(Recalibration, recal_id)
            if recal is not None and recal.attempt == attempt:
                workflow.fail(db, recal, "solving", f"identification failed: {_reason(exc)}")
        return
    with unit_of_work(ctx.database) as db:
        # locked: a duplicate solve (re-enqueued by the recovery sweep while this one ran) that
        # read the row first would otherwise add a second candidate and validation job before
        # its compare-and-set fails (PostgreSQL; SQLite's BEGIN IMMEDIATE serialises anyway)
        recal = db.get(Recalibration, recal_id, with_for_update=True)
        if recal is None or recal.attempt != attempt or recal.state != "solving":
            return
        robot = db.get(Robot, recal.robot_id)
        assert robot is not None
        version = robots.create_parameter_version(
            db,
            robot,
            ParameterVersionCreate(
                result=result_doc,
                session_id=recal.session_id,
                note=f"recalibration {recal.id}",
            ),
            recal.created_by_id,
        )
        try:
            targets, o3 = check_targets_deg(db, robot, version)
        except Exception as exc:
            workflow.fail(db, recal, "solving", f"no validation targets: {_reason(exc)}")
            return
        from app.models import CheckSet
        from app.monitoring.service import make_check_job

        fixture = robots.current_fixture(db, robot.cell_id)
        assert fixture is not None
        # a check set that is not current: it becomes current on approval
        cs = CheckSet(
            robot_id=robot.id,
            parameter_version_id=version.id,
            position=fixture.home_position,
            targets_deg=targets,
            o3_mm=o3,
            is_current=False,
        )
        db.add(cs)
        db.flush()
        job = make_check_job(
            db, workflow.cell_of(db, recal), robot, cs, "validation", recalibration_id=recal.id
        )
        validation: dict[str, Any] = {
            "job_id": job.id,
            "check_set_id": cs.id,
            "targets_deg": targets,
            "o3_mm": o3,
            "residual_rms_mm": float(np.sqrt(np.mean(np.sum(result.residual_mm**2, axis=1)))),
            "n_readings": len(result.residual_mm),
        }
        workflow._advance(
            db,
            recal,
            "solving",
            state="validating",
            candidate_version_id=version.id,
            validation=validation,
        )


@task("jobs.validate_recalibration", retries=1, retry_delay_s=2.0)
def validate_recalibration(ctx: TaskContext, recal_id: int) -> None:
    """The new and the old parameters' absolute TCP error at the validation targets."""
    from app.monitoring.service import job_readings

    with unit_of_work(ctx.database) as db:
        recal = db.get(Recalibration, recal_id)
        if recal is None or recal.state != "validating" or recal.validation is None:
            return
        job = db.get(Job, recal.validation["job_id"])
        if job is None or job.state != "completed":
            return
        robot = db.get(Robot, recal.robot_id)
        fixture = robots.current_fixture(db, recal.cell_id)
        assert robot is not None and fixture is not None
        q, d = job_readings(db, job)
        home = np.asarray(fixture.positions_mm[int(job.position or 1) - 1], float)
        new = db.get(ParameterVersion, recal.candidate_version_id)
        old = (
            db.get(ParameterVersion, recal.previous_version_id)
            if recal.previous_version_id
            else None
        )
        assert new is not None
        after = workflow.model_errors_mm(new, home, q, d)
        v = dict(recal.validation)
        v.update(
            after_rms_mm=float(np.sqrt(np.mean(after**2))),
            after_max_mm=float(after.max()),
            errors_after_mm=after.round(6).tolist(),
            warning_mm=robot.warning_level_mm,
            passed=bool(after.max() < robot.warning_level_mm),
        )
        if old is not None:
            before = workflow.model_errors_mm(old, home, q, d)
            v.update(
                before_rms_mm=float(np.sqrt(np.mean(before**2))),
                before_max_mm=float(before.max()),
                errors_before_mm=before.round(6).tolist(),
            )
        else:
            v.update(before_rms_mm=None, before_max_mm=None, errors_before_mm=None)
        workflow._advance(db, recal, "validating", state="awaiting_approval", validation=v)
