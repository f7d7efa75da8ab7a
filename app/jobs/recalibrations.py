"""/api/v1/recalibrations: the operator's side of the recalibration workflow."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.deps import CurrentOperator, CurrentViewer, PageDep, QueueDep, SessionDep
from app.jobs import workflow
from app.jobs.schemas import (
    MountIn,
    ReasonIn,
    RecalibrationCreate,
    RecalibrationOut,
    RecalibrationProgress,
)
from app.models import Recalibration
from app.pagination import Page, paginate
from app.robots.service import get_robot
from app.schemas import Id

router = APIRouter(prefix="/api/v1", tags=["recalibrations"])


def recal_out(db: Session, r: Recalibration) -> RecalibrationOut:
    current = (
        int(r.position_order[r.step])
        if r.state in ("awaiting_mount", "measuring") and r.step < len(r.position_order)
        else None
    )
    return RecalibrationOut(
        id=r.id,
        cell_id=r.cell_id,
        robot_id=r.robot_id,
        state=r.state,
        n_configurations=r.n_configurations,
        position_order=list(r.position_order),
        step=r.step,
        current_position=current,
        next_action=workflow.next_action(r),
        progress=RecalibrationProgress(**workflow.progress(db, r)),
        session_id=r.session_id,
        candidate_version_id=r.candidate_version_id,
        previous_version_id=r.previous_version_id,
        validation=r.validation,
        estimated_cell_time_min=(r.plan or {}).get("estimated_cell_time_min"),
        alarm_id=r.alarm_id,
        reason=r.reason,
        failure_reason=r.reason if r.state == "failed" else None,
        created_at=r.created_at,
        updated_at=r.updated_at,
        finished_at=r.finished_at,
    )


@router.post("/recalibrations", response_model=RecalibrationOut, status_code=201)
def create(
    body: RecalibrationCreate, db: SessionDep, user: CurrentOperator, queue: QueueDep
) -> RecalibrationOut:
    """Plan a recalibration (DETMAX over the pool, on the task queue); it then waits for the
    operator to mount the device at each position in turn."""
    robot = get_robot(db, body.robot_id, "body.robot_id")
    return recal_out(db, workflow.create(db, queue, robot, body.n_configurations, user))


@router.get("/recalibrations", response_model=Page[RecalibrationOut])
def list_recalibrations(
    db: SessionDep,
    user: CurrentViewer,
    page: PageDep,
    robot_id: Annotated[Id | None, Query()] = None,
    state: Annotated[str | None, Query(max_length=32)] = None,
) -> dict[str, Any]:
    stmt = select(Recalibration).order_by(Recalibration.id.desc())
    if robot_id is not None:
        stmt = stmt.where(Recalibration.robot_id == robot_id)
    if state is not None:
        stmt = stmt.where(Recalibration.state == state)
    out = paginate(db, stmt, page.limit, page.offset)
    out["items"] = [recal_out(db, r) for r in out["items"]]
    return out


@router.get("/recalibrations/{recalibration_id}", response_model=RecalibrationOut)
def get(recalibration_id: Id, db: SessionDep, user: CurrentViewer) -> RecalibrationOut:
    return recal_out(db, workflow.get(db, recalibration_id))


@router.post("/recalibrations/{recalibration_id}/confirm-mount", response_model=RecalibrationOut)
def confirm_mount(
    recalibration_id: Id, body: MountIn, db: SessionDep, user: CurrentOperator
) -> RecalibrationOut:
    """The device is mounted at ``position``: its configurations go to the gateway."""
    recal = workflow.get(db, recalibration_id)
    workflow.confirm_mount(db, recal, body.position, user)
    return recal_out(db, recal)


@router.post("/recalibrations/{recalibration_id}/approve", response_model=RecalibrationOut)
def approve(recalibration_id: Id, db: SessionDep, user: CurrentOperator) -> RecalibrationOut:
    """Activate the new parameters; the validation readings become the check baseline."""
    return recal_out(db, workflow.approve(db, workflow.get(db, recalibration_id), user))


@router.post("/recalibrations/{recalibration_id}/reject", response_model=RecalibrationOut)
def reject(
    recalibration_id: Id, body: ReasonIn, db: SessionDep, user: CurrentOperator
) -> RecalibrationOut:
    recal = workflow.reject(db, workflow.get(db, recalibration_id), user, body.reason)
    return recal_out(db, recal)


@router.post("/recalibrations/{recalibration_id}/cancel", response_model=RecalibrationOut)
def cancel(
    recalibration_id: Id, body: ReasonIn, db: SessionDep, user: CurrentOperator
) -> RecalibrationOut:
    recal = workflow.cancel(db, workflow.get(db, recalibration_id), user, body.reason)
    return recal_out(db, recal)
