"""Named tasks of the recalibration workflow: planning, solving, validating.

Each opens a unit of work, calls the service, and closes it; planning and solving compute
between two units of work (they take seconds: no transaction is held while they run). The
names keep their ``jobs.`` prefix: the recovery sweep (app/system/tasks.py) and queues with
work in flight know them by these.
"""

from __future__ import annotations

from app.db import unit_of_work
from app.queue import TaskContext, task
from app.recalibration import compute, repository
from app.recalibration.service import PLAN_TASK, SOLVE_TASK, VALIDATE_TASK


@task(PLAN_TASK, retries=1, retry_delay_s=2.0)
def plan_recalibration(ctx: TaskContext, recal_id: int) -> None:
    """The plan, or (adaptive) after each batch the prediction and the next batch or stop."""
    with unit_of_work(ctx.database) as db:
        inputs = compute.plan_inputs(db, recal_id)
    if inputs is not None:
        outcome = compute.plan(inputs)
        with unit_of_work(ctx.database) as db:
            compute.store_plan(db, inputs, outcome, ctx.queue)


@task(SOLVE_TASK, retries=1, retry_delay_s=2.0)
def solve_recalibration(ctx: TaskContext, recal_id: int) -> None:
    """Identify from all positions' readings; a candidate version; the validation check."""
    with unit_of_work(ctx.database) as db:
        inputs = compute.solve_inputs(db, recal_id)

    def step(done: int, total: int) -> None:  # the job page's live progress
        with unit_of_work(ctx.database) as db:
            repository.record_solve_progress(db, recal_id, done, total)

    if inputs is not None:
        outcome = compute.solve(inputs, step)
        with unit_of_work(ctx.database) as db:
            compute.store_solution(db, inputs, outcome)


@task(VALIDATE_TASK, retries=1, retry_delay_s=2.0)
def validate_recalibration(ctx: TaskContext, recal_id: int) -> None:
    """The new and the old parameters' absolute TCP error at the validation targets."""
    with unit_of_work(ctx.database) as db:
        compute.validate(db, recal_id)
