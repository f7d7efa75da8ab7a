"""Open: /healthz and /metrics. Admins: the audit log."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response
from fastapi.responses import PlainTextResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from sqlalchemy import select, text

from app.db import Database
from app.deps import CurrentAdmin, PageDep, SessionDep
from app.errors import problem_response
from app.models import AuditEntry
from app.pagination import Page, paginate
from app.schemas import AuditOut

router = APIRouter()


@router.get("/healthz", tags=["system"])
def healthz(request: Request) -> dict[str, Any]:
    """Open. 200 with the database reachable; 503 (problem+json) otherwise."""
    database: Database = request.app.state.database
    try:
        with database.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as exc:  # any driver error means unhealthy
        return problem_response(  # type: ignore[return-value]
            503, f"database unreachable: {type(exc).__name__}", "database"
        )
    return {"status": "ok", "database": database.engine.dialect.name}


@router.get("/metrics", tags=["system"], response_class=PlainTextResponse)
def metrics(request: Request) -> Response:
    """Open. Prometheus text format."""
    return Response(
        generate_latest(request.app.state.metrics.registry), media_type=CONTENT_TYPE_LATEST
    )


@router.get("/api/v1/audit", tags=["audit"], response_model=Page[AuditOut])
def audit_log(db: SessionDep, admin: CurrentAdmin, page: PageDep) -> dict[str, Any]:
    return paginate(db, select(AuditEntry).order_by(AuditEntry.id.desc()), page.limit, page.offset)
