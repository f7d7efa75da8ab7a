"""Operator routes for measurement sessions."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse

from app.deps import CurrentOperator, CurrentViewer, PageDep, SessionDep
from app.models import MeasurementSession
from app.pagination import Page, paginate
from app.schemas import Id
from app.sessions import repository, service
from app.sessions.schemas import ReadingOut, SessionKind, SessionOut, SessionUpload

router = APIRouter(prefix="/api/v1", tags=["sessions"])


def _out(db: Any, ms: MeasurementSession, n_readings: int | None = None) -> SessionOut:
    out = SessionOut.model_validate(ms)
    out.n_readings = repository.n_readings(db, ms.id) if n_readings is None else n_readings
    out.n_points = service.n_points(ms)
    out.n_constraints = service.n_constraints(ms)
    return out


@router.get("/sessions", response_model=Page[SessionOut])
def list_sessions(
    db: SessionDep,
    user: CurrentViewer,
    page: PageDep,
    cell_id: Annotated[Id | None, Query()] = None,
    robot_id: Annotated[Id | None, Query()] = None,
    kind: Annotated[SessionKind | None, Query()] = None,
) -> dict[str, Any]:
    stmt = repository.listing(cell_id, robot_id, kind)
    out = paginate(db, stmt, page.limit, page.offset)
    counts = repository.n_readings_of(db, [ms.id for ms in out["items"]])
    out["items"] = [_out(db, ms, counts[ms.id]) for ms in out["items"]]
    return out


@router.post("/sessions", response_model=SessionOut, status_code=201)
def upload_session(body: SessionUpload, db: SessionDep, user: CurrentOperator) -> SessionOut:
    """Store a multical.session/1 document (validated; errors name the field)."""
    return _out(db, service.upload(db, body, user))


@router.get("/sessions/{session_id}", response_model=SessionOut)
def get_session(session_id: Id, db: SessionDep, user: CurrentViewer) -> SessionOut:
    return _out(db, repository.get(db, session_id))


@router.get("/sessions/{session_id}/readings", response_model=Page[ReadingOut])
def list_readings(
    session_id: Id, db: SessionDep, user: CurrentViewer, page: PageDep
) -> dict[str, Any]:
    repository.get(db, session_id)
    return paginate(db, repository.readings_listing(session_id), page.limit, page.offset)


@router.get("/sessions/{session_id}/export")
def export_session(session_id: Id, db: SessionDep, user: CurrentViewer) -> JSONResponse:
    """The session as a multical.session/1 download, an uploaded tracker or point-constraint
    session as multical.session/2 (`multical calibrate` reads either)."""
    ms = repository.get(db, session_id)
    return JSONResponse(
        service.export(db, ms),
        headers={"Content-Disposition": f'attachment; filename="session{ms.id}.json"'},
    )
