"""``/viser/`` (the viser client page and its WebSocket, proxied to the local viser server)
and ``GET /api/v1/viewer/scene``, all behind the login.

The viser client derives its WebSocket URL from the page's URL (``location.href`` with
``http`` -> ``ws``, the query and a trailing slash dropped), so the page at ``/viser/`` opens
``ws://<host>/viser``: that path (and ``/viser/``) take the WebSocket. Without a live login
session the upgrade is refused before it is accepted (HTTP 403 to the browser), and the page
answers 401 (a browser asking for HTML is sent to /login).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated, Any

import httpx
from fastapi import APIRouter, FastAPI, Query, Request, WebSocket
from fastapi.responses import JSONResponse, RedirectResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.websockets import WebSocketDisconnect

from app.dashboard.auth import SESSION_COOKIE, cookie_user
from app.db import Database
from app.deps import CurrentOperator, CurrentViewer
from app.errors import ProblemError
from app.settings import Settings
from app.viewer.server import Viewer

router = APIRouter()  # API and WebSocket routes (on the app)
page_router = APIRouter()  # the client page (mounted with the dashboard pages)
WS_UNAUTHORIZED = 4401
_HOP_HEADERS = {"content-encoding", "content-length", "transfer-encoding", "connection"}


def _viewer(app: Any) -> Viewer:
    viewer: Viewer | None = getattr(app.state, "viewer", None)
    if viewer is None:
        raise ProblemError(503, "the 3D viewer is disabled (MULTICAL_VIEWER_ENABLED)", field="")
    return viewer


def _logged_in(conn: Request | WebSocket) -> bool:
    database: Database = conn.app.state.database
    with database.session(write=False) as db:
        return cookie_user(db, conn.cookies.get(SESSION_COOKIE)) is not None


def _same_origin(ws: WebSocket) -> bool:
    """Refuse cross-site WebSocket hijacking: an Origin, when sent, must be this host."""
    origin = ws.headers.get("origin")
    if not origin:
        return True
    return origin.split("://", 1)[-1].rstrip("/") == ws.headers.get("host", "")


@page_router.get("/viser", include_in_schema=False)
def viser_root() -> RedirectResponse:
    return RedirectResponse("/viser/", status_code=307)


@page_router.get("/viser/{path:path}", include_in_schema=False)
async def viser_page(
    path: str,
    request: Request,
    robot_id: Annotated[int | None, Query()] = None,
    session_id: Annotated[int | None, Query()] = None,
) -> Response:
    """The viser client (one self-contained page). ``?robot_id=&session_id=`` select what the
    shared scene shows (the robot and job pages embed it so)."""
    if not await run_in_threadpool(_logged_in, request):
        if "text/html" in request.headers.get("accept", ""):
            return RedirectResponse("/login?next=/viser/", status_code=303)
        return JSONResponse(
            {"title": "Not authenticated", "status": 401, "detail": "log in first"},
            status_code=401,
            media_type="application/problem+json",
        )
    viewer = _viewer(request.app)
    port = await run_in_threadpool(viewer.ensure_started)
    if robot_id is not None:
        await run_in_threadpool(viewer.select, robot_id, session_id)
    async with httpx.AsyncClient(timeout=30.0) as client:
        upstream = await client.get(
            f"http://127.0.0.1:{port}/{path}", headers={"Accept-Encoding": "identity"}
        )
    headers = {k: v for k, v in upstream.headers.items() if k.lower() not in _HOP_HEADERS}
    headers["Cache-Control"] = "no-store"
    return Response(upstream.content, status_code=upstream.status_code, headers=headers)


async def _pump_client_to_upstream(ws: WebSocket, upstream: Any) -> None:
    while True:
        message = await ws.receive()
        if message["type"] == "websocket.disconnect":
            return
        if message.get("bytes") is not None:
            await upstream.send(message["bytes"])
        elif message.get("text") is not None:
            await upstream.send(message["text"])


async def _pump_upstream_to_client(ws: WebSocket, upstream: Any) -> None:
    async for message in upstream:
        if isinstance(message, bytes):
            await ws.send_bytes(message)
        else:
            await ws.send_text(message)


@router.websocket("/viser")
@router.websocket("/viser/")
async def viser_socket(ws: WebSocket) -> None:
    """Proxy the viser WebSocket; refused (before accepting) without a live login session."""
    if not _same_origin(ws) or not await run_in_threadpool(_logged_in, ws):
        await ws.close(code=WS_UNAUTHORIZED)
        return
    from websockets.asyncio.client import connect

    viewer = _viewer(ws.app)
    port = await run_in_threadpool(viewer.ensure_started)
    protocols = [
        p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()
    ]
    async with connect(
        f"ws://127.0.0.1:{port}/",
        subprotocols=protocols or None,  # type: ignore[arg-type]
        max_size=None,
        compression=None,
        open_timeout=10,
    ) as upstream:
        await ws.accept(subprotocol=upstream.subprotocol)
        tasks = [
            asyncio.create_task(_pump_client_to_upstream(ws, upstream)),
            asyncio.create_task(_pump_upstream_to_client(ws, upstream)),
        ]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            for task in tasks:
                with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, Exception):
                    await task
    with contextlib.suppress(Exception):
        await ws.close()


@router.get("/api/v1/viewer/scene", tags=["viewer"])
async def viewer_scene(request: Request, user: CurrentViewer) -> dict[str, Any]:
    """What the 3D view's scene holds now: the robot and session shown, and every node with
    its kind and point count (the viser server runs inside the app process)."""
    viewer = _viewer(request.app)
    await run_in_threadpool(viewer.ensure_started)
    return viewer.summary()


@router.post("/api/v1/viewer/refresh", tags=["viewer"])
async def viewer_refresh(request: Request, user: CurrentOperator) -> dict[str, Any]:
    """Re-read the shown robot and session from the database (after new data). Operators
    only: the scene is shared by every user (issue 17 item 9)."""
    viewer = _viewer(request.app)
    await run_in_threadpool(viewer.ensure_started)
    await run_in_threadpool(viewer.refresh)
    return viewer.summary()


def install(app: FastAPI, settings: Settings) -> None:
    """The viewer object (started on first use: most processes, and tests, never need it),
    its routes, and its stop at shutdown (wrapping whatever lifespan the app has)."""
    app.state.viewer = (
        Viewer(app.state.database, port=settings.viewer_port) if settings.viewer_enabled else None
    )
    app.include_router(router)
    inner = app.router.lifespan_context

    @asynccontextmanager
    async def lifespan(a: Any) -> AsyncIterator[Any]:
        try:
            async with inner(a) as state:
                yield state
        finally:
            if app.state.viewer is not None:
                await run_in_threadpool(app.state.viewer.stop)

    app.router.lifespan_context = lifespan
