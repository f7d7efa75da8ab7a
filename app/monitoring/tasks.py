"""Named tasks of the monitoring domain (a check's evaluation, which reacts across domains,
is ``monitoring.evaluate_check`` in :mod:`app.reactions`)."""

from __future__ import annotations

from app.db import unit_of_work
from app.monitoring import service
from app.queue import TaskContext, task


@task("monitoring.make_check_set", retries=1, retry_delay_s=2.0)
def make_check_set(ctx: TaskContext, version_id: int) -> None:
    """Check targets for a version activated outside a recalibration (rollback, upload); its
    first check becomes the baseline."""
    with unit_of_work(ctx.database) as db:
        service.ensure_check_set(db, version_id)
