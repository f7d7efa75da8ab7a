"""Live parts of the pages, polled by static/live.js: the same partial templates the pages
include, answered with an ETag so an unchanged part costs a 304 and no DOM work. Without a
live login session: 401 (the script stops)."""

from __future__ import annotations

import hashlib

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, Response

from app.dashboard import context
from app.dashboard.filters import AlarmQuery
from app.dashboard.render import templates
from app.deps import SessionDep, get_settings
from app.models import Robot

router = APIRouter(prefix="/live")


def _part(request: Request, name: str, ctx: dict[str, object]) -> Response:
    body = templates.get_template(name).render({"request": request, **ctx})
    etag = '"' + hashlib.sha256(body.encode()).hexdigest()[:32] + '"'
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers={"ETag": etag})
    return HTMLResponse(body, headers={"ETag": etag, "Cache-Control": "no-store"})


@router.get("/fleet", response_class=HTMLResponse)
def fleet(request: Request, db: SessionDep, user: context.PageUser) -> Response:
    if user is None:
        return Response(status_code=401)
    return _part(request, "_fleet.html", context.fleet(db, get_settings(request)))


@router.get("/robots/{robot_id}/status", response_class=HTMLResponse)
def robot_status(
    request: Request, robot_id: int, db: SessionDep, user: context.PageUser
) -> Response:
    robot = db.get(Robot, robot_id)
    if user is None:
        return Response(status_code=401)
    if robot is None:
        return Response(status_code=404)
    status = context.robot_status(db, robot, get_settings(request))
    return _part(request, "_robot_status.html", status)


@router.get("/alarms", response_class=HTMLResponse)
def alarms(request: Request, db: SessionDep, user: context.PageUser) -> Response:
    if user is None:
        return Response(status_code=401)
    q = AlarmQuery.parse(request.query_params)
    return _part(request, "_alarm_cards.html", context.alarms(db, user, q))
