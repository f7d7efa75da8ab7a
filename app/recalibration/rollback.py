"""Rollback: a version that was active before becomes active again, as an activation like
any other. Never commits.

A rollback returns to parameters judged against the robot as it was then; the robot has
drifted since. So it is measured again first: a rollback job (a ``recalibrations`` row of
kind ``rollback``) runs the version's check targets at the home position as a validation
check, the same gate judges it (recorded, frozen), and an operator approves it as a
recalibration's candidate:

    (operator: start) validating ──(gateway completes the check; validate task)──>
      awaiting_approval ──(approve, through the gate)──> active
    (reject -> rejected: the active version stays; cancel; the check fails -> failed)

Activating a superseded version by its own route without such a fresh verdict is refused
(app/robots/gate.py, ``stale_for_rollback``) unless an admin overrides with a reason. The
version's ``activated_by_id`` names who rolled back, not its first approver.

:func:`preview` states what the rollback returns to: the age of the version's validation and
the drift since (the checks' robot drift, each against the baseline of the version active
then; their sum is an upper bound of how far the robot is from that validation).
"""

from __future__ import annotations

from sqlalchemy.orm import Session

from app import audit, clock
from app.errors import ProblemError
from app.models import ParameterVersion, Recalibration, User
from app.models.jobs import JobPurpose, RecalibrationState
from app.monitoring import service as monitoring
from app.recalibration import repository
from app.recalibration.schemas import DriftPeriodOut, RollbackOut
from app.robots import service as robots


def age_words(age_s: float) -> str:
    """``24.0 h``; ``3.2 days (77.0 h)`` past two days; minutes below an hour."""
    h = age_s / 3600.0
    if h < 1.0:
        return f"{age_s / 60.0:.0f} min"
    if h < 48.0:
        return f"{h:.1f} h"
    return f"{h / 24.0:.1f} days ({h:.0f} h)"


def preview(
    db: Session, version: ParameterVersion, rollback: Recalibration | None = None
) -> RollbackOut:
    """The version's age and the robot's drift since it was validated (before ``rollback``:
    a rollback job's own fresh check is not what it returns to)."""
    row = repository.latest_verdict(db, version.id, rollback.id if rollback else None)
    if row is not None and row.judged_at is not None:
        since, how = row.judged_at, f"its {row.basis} verdict was judged"
    elif version.approved_at is not None:
        since, how = version.approved_at, "it was approved (no verdict time recorded)"
    else:
        since, how = version.created_at, "it was stored (never validated)"
    active = robots.active_version(db, version.robot_id)
    periods: list[DriftPeriodOut] = []
    for number, drift_mm, at in repository.checks_since(db, version.robot_id, since):
        last = periods[-1] if periods else None
        if last is None or last.version != number:
            periods.append(
                DriftPeriodOut(
                    version=number,
                    checks=1,
                    first_at=at,
                    last_at=at,
                    last_drift_mm=drift_mm,
                    max_drift_mm=drift_mm,
                )
            )
        else:
            last.checks += 1
            last.last_at, last.last_drift_mm = at, drift_mm
            last.max_drift_mm = max(last.max_drift_mm, drift_mm)
    drift = sum(p.last_drift_mm for p in periods) if periods else None
    age_s = max(0.0, (clock.now() - since).total_seconds())
    n = sum(p.checks for p in periods)
    if periods:
        parts = "; ".join(
            f"{p.last_drift_mm:.3f} mm at the last of {p.checks} "
            f"check{'s' if p.checks > 1 else ''} with v{p.version}"
            for p in periods
        )
        drifted = f"the robot has drifted up to {drift:.3f} mm since ({parts})"
    else:
        drifted = "no check has measured the robot since"
    summary = (
        f"v{version.version} was validated {age_words(age_s)} ago ({how} at "
        f"{since.isoformat(timespec='seconds')}); {drifted}."
    )
    open_job = repository.open_rollback(db, version.id)
    return RollbackOut(
        version_id=version.id,
        version=version.version,
        status=version.status,
        active_version=active.version if active else None,
        validated_at=since,
        validated_how=how,
        age_s=age_s,
        age=age_words(age_s),
        checks_since=n,
        drift_periods=periods,
        drift_since_mm=drift,
        summary=summary,
        needs_check=version.status == "superseded",
        open_rollback_id=open_job.id if open_job else None,
    )


def start(db: Session, version: ParameterVersion, actor: User) -> Recalibration:
    """A rollback job: the version's check targets at the home position, as a validation."""
    if version.status != "superseded":
        raise ProblemError(
            409,
            f"v{version.version} is {version.status}: a rollback returns to a version that was "
            "active before (superseded)",
            field="path.version_id",
        )
    robot = robots.get_robot(db, version.robot_id, "path.version_id")
    active = robots.active_version(db, robot.id)
    running = repository.open_for_robot(db, robot.id)
    if running is not None:
        raise ProblemError(
            409,
            f"{running.kind} {running.id} of this robot is {running.state}; finish or cancel "
            "it first",
            field="path.version_id",
        )
    cell = robots.get_cell(db, robot.cell_id, "path.version_id")
    fixture = robots.current_fixture(db, cell.id)
    if fixture is None:
        raise ProblemError(409, "the cell has no current fixture", field="path.version_id")
    before = repository.latest_check_set(db, version.id)
    if before is not None and before.position == fixture.home_position:
        cs = monitoring.new_check_set(
            db, robot, version, current=False, targets_deg=before.targets_deg, o3_mm=before.o3_mm
        )
        cs.paths = before.paths  # the same targets, the same ways to them
    else:  # the home position moved: targets chosen for it
        cs = monitoring.new_check_set(db, robot, version, current=False)
    recal = Recalibration(
        kind="rollback",
        cell_id=cell.id,
        robot_id=robot.id,
        state=RecalibrationState.VALIDATING,
        n_configurations=0,
        position_order=[],
        candidate_version_id=version.id,
        previous_version_id=active.id if active else None,
        created_by_id=actor.id,
    )
    db.add(recal)
    db.flush()
    job = monitoring.make_check_job(
        db, cell, robot, cs, JobPurpose.VALIDATION, recalibration_id=recal.id,
        created_by_id=actor.id,
    )  # fmt: skip
    recal.validation = {
        "job_id": job.id,
        "check_set_id": cs.id,
        "targets_deg": cs.targets_deg,
        "o3_mm": cs.o3_mm,
    }
    db.flush()
    audit.record(
        db,
        actor,
        "recalibration.rollback",
        "recalibration",
        recal.id,
        version_id=version.id,
        version=version.version,
        active_version_id=active.id if active else None,
        summary=preview(db, version, recal).summary,
    )
    return recal
