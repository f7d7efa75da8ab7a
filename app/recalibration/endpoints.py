"""/api/v1/recalibrations: the operator's side of the recalibration workflow."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Query

from app import reactions
from app.deps import CurrentOperator, CurrentViewer, PageDep, QueueDep, SessionDep
from app.models.jobs import RecalibrationState
from app.pagination import Page, paginate
from app.recalibration import constraints, repository, rollback, service, tracker
from app.recalibration.schemas import (
    ApproveIn,
    MountIn,
    ReasonIn,
    RecalibrationCreate,
    RecalibrationOut,
    RollbackOut,
)
from app.robots import gate
from app.robots.service import get_robot, get_version
from app.schemas import Id

router = APIRouter(prefix="/api/v1", tags=["recalibrations"])


@router.post("/recalibrations", response_model=RecalibrationOut, status_code=201)
def create(
    body: RecalibrationCreate, db: SessionDep, user: CurrentOperator, queue: QueueDep
) -> RecalibrationOut:
    """Plan a recalibration (DETMAX over the pool, on the task queue); it then waits for the
    operator to mount the device at each position in turn. ``policy: adaptive`` plans batch
    by batch and stops when the predicted error reaches the target (or the budget)."""
    robot = get_robot(db, body.robot_id, "body.robot_id")
    recal = service.propose(
        db,
        queue,
        robot,
        body.n_configurations,
        user,
        policy=body.policy,
        target_mm=body.target_mm,
    )
    return service.describe(db, recal)


@router.post(
    "/robots/{robot_id}/tracker-sessions",
    response_model=RecalibrationOut,
    status_code=201,
    tags=["sessions"],
)
def upload_tracker_session(
    robot_id: Id,
    db: SessionDep,
    user: CurrentOperator,
    queue: QueueDep,
    document: Annotated[
        dict[str, Any],
        Body(
            description="a multical.session/2 document with a 'tracker' section (points or "
            "poses; multical import writes one)"
        ),
    ],
    note: Annotated[str, Query(max_length=1000)] = "",
) -> RecalibrationOut:
    """Store a tracker session for the robot (validated by the library; a 422 names the
    field and stores nothing) and identify it on the task queue: every 4th reading is held
    out, the candidate version is judged on those by the approval gate (recorded with its
    levels), and it is approved as a recalibration's (``POST /recalibrations/{id}/approve``).
    The answer is that recalibration (``source: tracker``; ``session_id`` the session)."""
    robot = get_robot(db, robot_id, "path.robot_id")
    return service.describe(db, tracker.upload(db, queue, robot, document, note, user))


@router.post(
    "/robots/{robot_id}/constraint-sessions",
    response_model=RecalibrationOut,
    status_code=201,
    tags=["sessions"],
)
def upload_constraint_session(
    robot_id: Id,
    db: SessionDep,
    user: CurrentOperator,
    queue: QueueDep,
    document: Annotated[
        dict[str, Any],
        Body(
            description="a multical.session/2 document with a 'constraints' block (point "
            "constraints over several placements; multical import mukca writes one)"
        ),
    ],
    note: Annotated[str, Query(max_length=1000)] = "",
) -> RecalibrationOut:
    """Store a point-constraint session for the robot (validated by the library; a 422 names
    the field and stores nothing) and identify it on the task queue: every 4th reading of
    each placement's socket is held out, the setting (plain, Huber, ridges) is chosen by
    joint-space cross-validation on the kept readings, and the candidate version is judged
    on the held-out readings (the distance of the predicted ball centre from its fitted
    socket, mm) by the approval gate, recorded with its levels, and approved as a
    recalibration's (``POST /recalibrations/{id}/approve``). The answer is that
    recalibration (``source: constraints``; ``session_id`` the session)."""
    robot = get_robot(db, robot_id, "path.robot_id")
    return service.describe(db, constraints.upload(db, queue, robot, document, note, user))


@router.get("/recalibrations", response_model=Page[RecalibrationOut])
def list_recalibrations(
    db: SessionDep,
    user: CurrentViewer,
    page: PageDep,
    robot_id: Annotated[Id | None, Query()] = None,
    state: Annotated[RecalibrationState | None, Query()] = None,
) -> dict[str, Any]:
    out = paginate(db, repository.listing(robot_id, state), page.limit, page.offset)
    ids = [r.id for r in out["items"]]
    readings = repository.calibration_readings_of(db, ids)
    verdicts = gate.of_recalibrations(db, ids)
    out["items"] = [service.describe(db, r, readings[r.id], verdicts[r.id]) for r in out["items"]]
    return out


@router.get("/recalibrations/{recalibration_id}", response_model=RecalibrationOut)
def get(recalibration_id: Id, db: SessionDep, user: CurrentViewer) -> RecalibrationOut:
    return service.describe(db, repository.get(db, recalibration_id))


@router.post("/recalibrations/{recalibration_id}/confirm-mount", response_model=RecalibrationOut)
def confirm_mount(
    recalibration_id: Id, body: MountIn, db: SessionDep, user: CurrentOperator
) -> RecalibrationOut:
    """The device is mounted at ``position``: its configurations go to the gateway."""
    recal = repository.get(db, recalibration_id)
    service.confirm_mount(db, recal, body.position, user)
    return service.describe(db, recal)


@router.post("/recalibrations/{recalibration_id}/approve", response_model=RecalibrationOut)
def approve(
    recalibration_id: Id, db: SessionDep, user: CurrentOperator, body: ApproveIn | None = None
) -> RecalibrationOut:
    """Activate the new parameters through the approval gate (``verdict``, the recorded one):
    a candidate that failed its validation is refused (409) unless an admin sends
    ``override: true`` with a ``reason`` (audited, and shown with the verdict for good); one
    judged on other levels than the robot's now needs ``revalidate`` first (409). The
    validation readings become the check baseline."""
    override = gate.Override(body.reason or "") if body is not None and body.override else None
    recal = reactions.approve_recalibration(
        db, repository.get(db, recalibration_id), user, override
    )
    return service.describe(db, recal)


@router.post("/recalibrations/{recalibration_id}/revalidate", response_model=RecalibrationOut)
def revalidate(recalibration_id: Id, db: SessionDep, user: CurrentOperator) -> RecalibrationOut:
    """Validate the candidate again (the device at home): a new validation check, judged
    against the robot's levels then; the earlier verdicts stay as recorded. Approving after
    a level change needs it."""
    recal = repository.get(db, recalibration_id)
    service.revalidate(db, recal, user)
    return service.describe(db, recal)


@router.post("/recalibrations/{recalibration_id}/reject", response_model=RecalibrationOut)
def reject(
    recalibration_id: Id, body: ReasonIn, db: SessionDep, user: CurrentOperator
) -> RecalibrationOut:
    recal = service.reject(db, repository.get(db, recalibration_id), user, body.reason)
    return service.describe(db, recal)


@router.post("/recalibrations/{recalibration_id}/cancel", response_model=RecalibrationOut)
def cancel(
    recalibration_id: Id, body: ReasonIn, db: SessionDep, user: CurrentOperator
) -> RecalibrationOut:
    recal = service.cancel(db, repository.get(db, recalibration_id), user, body.reason)
    return service.describe(db, recal)


@router.get(
    "/parameter-versions/{version_id}/rollback",
    response_model=RollbackOut,
    tags=["parameter versions"],
)
def rollback_preview(version_id: Id, db: SessionDep, user: CurrentViewer) -> RollbackOut:
    """What rolling back to this version returns to: the age of its validation and the
    robot's drift since (mm), and whether a fresh check is needed (a superseded version:
    always)."""
    return rollback.preview(db, get_version(db, version_id))


@router.post(
    "/parameter-versions/{version_id}/rollback",
    response_model=RecalibrationOut,
    status_code=201,
    tags=["parameter versions"],
)
def start_rollback(version_id: Id, db: SessionDep, user: CurrentOperator) -> RecalibrationOut:
    """Roll back to a superseded version as an activation like any other: the robot first
    runs its check targets at the home position (a validation check; the device must be
    there), the approval gate judges it (recorded), then an operator approves it on the job
    (``POST /recalibrations/{id}/approve``). The job's ``decided_by`` and the version's
    ``activated_by_id`` name who rolled back."""
    return service.describe(db, rollback.start(db, get_version(db, version_id), user))
