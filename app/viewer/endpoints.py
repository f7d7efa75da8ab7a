"""``/viser/`` (the viser client page and its WebSocket, proxied to the viewer process) and
``GET /api/v1/viewer/scene``, all behind the login. The viewer process (``multical viewer``,
:mod:`app.viewer.process`) is at ``MULTICAL_VIEWER_URL``: a child of ``multical serve`` in the
embedded default, a service of its own in a plant. This module imports no viser.

The embedding contract of the pages: ``/viser/?robot_id=R&session_id=S`` (both optional;
``embed=1|0``, default: embedded when the browser loads it in an iframe; ``program_id=P``:
that compensated program's targets drawn too). It answers with a redirect to
``/viser/view/R/S/embed|full/`` (``.../program/P/``; :mod:`app.viewer.access` says why),
whose WebSocket is ``/viser/view/R/S/MODE`` (``.../program/P``). Without a live login
session the page answers 401 (a browser asking for HTML is sent to /login) and the WebSocket
upgrade is refused before it is accepted (HTTP 403 to the browser). The viewer process closes
an open WebSocket when its login session ends; the proxy passes the close on.
"""

from __future__ import annotations

import asyncio
import contextlib
import posixpath
from typing import Annotated, Any
from urllib.parse import quote

import httpx
from fastapi import APIRouter, FastAPI, Query, Request, WebSocket
from fastapi.responses import JSONResponse, RedirectResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.websockets import WebSocketDisconnect
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from app.dashboard.auth import SESSION_COOKIE, cookie_user
from app.db import Database
from app.deps import CurrentViewer
from app.errors import ProblemError
from app.settings import Settings
from app.viewer.access import KEY_HEADER, ViewPath, parse_view, viewer_key

router = APIRouter()  # API and WebSocket routes (on the app)
page_router = APIRouter()  # the client page (mounted with the dashboard pages)
WS_UNAUTHORIZED = 4401
_HOP_HEADERS = {"content-encoding", "content-length", "transfer-encoding", "connection"}
STARTING_WAIT_S = 60.0  # a refused connection is retried this long: the viewer may be starting


class Upstream:
    """Where the viewer process is, and the key it wants."""

    def __init__(self, settings: Settings) -> None:
        self.url = settings.viewer_url.rstrip("/")
        self.key = viewer_key(settings)

    @property
    def ws_url(self) -> str:
        return self.url.replace("http://", "ws://", 1).replace("https://", "wss://", 1)


def _not_answering(upstream: Upstream) -> ProblemError:
    return ProblemError(
        503, f"the 3D viewer does not answer at {upstream.url} (MULTICAL_VIEWER_URL)", field=""
    )


async def _get(upstream: Upstream, path: str, **params: Any) -> httpx.Response:
    """GET from the viewer with the key, retrying refused connections while it starts."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + STARTING_WAIT_S
    headers = {"Accept-Encoding": "identity", KEY_HEADER: upstream.key}
    async with httpx.AsyncClient(timeout=30.0) as client:
        while True:
            try:
                return await client.get(f"{upstream.url}/{path}", headers=headers, params=params)
            except httpx.ConnectError:
                if loop.time() > deadline:
                    raise _not_answering(upstream) from None
                await asyncio.sleep(0.2)


async def _open_upstream(target: Upstream, path: str, ws: WebSocket) -> ClientConnection:
    """The viewer's WebSocket for ``path`` with the key and the browser's cookie and
    subprotocol, retrying refused connections while the viewer starts."""
    protocols = [
        p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()
    ]
    cookie = ws.cookies.get(SESSION_COOKIE, "")
    loop = asyncio.get_running_loop()
    deadline = loop.time() + STARTING_WAIT_S
    while True:
        try:
            return await connect(
                f"{target.ws_url}/{path}",
                subprotocols=protocols or None,  # type: ignore[arg-type]
                additional_headers={KEY_HEADER: target.key, "Cookie": f"{SESSION_COOKIE}={cookie}"},
                max_size=None,
                compression=None,
                open_timeout=10,
            )
        except OSError:
            if loop.time() > deadline:
                raise _not_answering(target) from None
            await asyncio.sleep(0.2)


def _upstream(app: Any) -> Upstream:
    upstream: Upstream | None = getattr(app.state, "viewer", None)
    if upstream is None:
        raise ProblemError(
            503,
            "the 3D viewer is not running: set MULTICAL_VIEWER_URL, or let `multical serve` "
            "start it (MULTICAL_VIEWER_ENABLED)",
            field="",
        )
    return upstream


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


def client_path(rest: str) -> str | None:
    """The viewer path to fetch for the rest of a view page's path, quoted (a ``?`` or ``#``
    in it stays part of the path); None for the viewer's own ``_multical/`` routes, which
    answer the proxy's key only and are not the browser's to reach (the scene summary of
    every user's views is there). Checked on the path as the viewer resolves it: ``..``,
    empty segments and letter case do not hide one."""
    resolved = posixpath.normpath("/" + rest)
    if any(part.lower().startswith("_multical") for part in resolved.split("/")):
        return None
    return quote(rest, safe="/")


def _not_logged_in(request: Request) -> Response:
    if "text/html" in request.headers.get("accept", ""):
        return RedirectResponse("/login?next=/viser/", status_code=303)
    return JSONResponse(
        {"title": "Not authenticated", "status": 401, "detail": "log in first"},
        status_code=401,
        media_type="application/problem+json",
    )


@page_router.get("/viser", include_in_schema=False)
def viser_root() -> RedirectResponse:
    return RedirectResponse("/viser/", status_code=307)


@page_router.get("/viser/{path:path}", include_in_schema=False)
async def viser_page(
    path: str,
    request: Request,
    robot_id: Annotated[int | None, Query()] = None,
    session_id: Annotated[int | None, Query()] = None,
    embed: Annotated[bool | None, Query()] = None,
    program_id: Annotated[int | None, Query()] = None,
) -> Response:
    """The viser client (one self-contained page) for one browser's own view."""
    if not await run_in_threadpool(_logged_in, request):
        return _not_logged_in(request)
    parsed = parse_view(path)
    if parsed is None:
        if embed is None:
            embed = request.headers.get("sec-fetch-dest") == "iframe"
        view = ViewPath(robot_id, session_id, embed, program_id)
        return RedirectResponse(f"/viser/{view.path()}/", status_code=307)
    rest = client_path(parsed[1])
    if rest is None:
        return JSONResponse(
            {
                "title": "Not Found",
                "status": 404,
                "detail": "the viewer's own routes are not served under /viser/; "
                "your views' scene is GET /api/v1/viewer/scene",
            },
            status_code=404,
            media_type="application/problem+json",
        )
    got = await _get(_upstream(request.app), rest)
    headers = {k: v for k, v in got.headers.items() if k.lower() not in _HOP_HEADERS}
    headers["Cache-Control"] = "no-store"
    return Response(got.content, status_code=got.status_code, headers=headers)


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
    with contextlib.suppress(ConnectionClosed):
        async for message in upstream:
            if isinstance(message, bytes):
                await ws.send_bytes(message)
            else:
                await ws.send_text(message)


async def _proxy(ws: WebSocket, view: ViewPath) -> None:
    if not _same_origin(ws) or not await run_in_threadpool(_logged_in, ws):
        await ws.close(code=WS_UNAUTHORIZED)
        return
    try:
        upstream = await _open_upstream(_upstream(ws.app), view.path(), ws)
    except ProblemError:
        await ws.close(code=1013)  # try again later
        return
    async with upstream:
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
    code = upstream.close_code if upstream.close_code not in (None, 1005, 1006) else 1000
    with contextlib.suppress(Exception):
        await ws.close(code=code, reason=upstream.close_reason or "")


@router.websocket("/viser/view/{robot}/{session}/{mode}")
async def viser_view_socket(ws: WebSocket, robot: str, session: str, mode: str) -> None:
    """The WebSocket of a view page; refused (before accepting) without a live login."""
    parsed = parse_view(f"view/{robot}/{session}/{mode}")
    if parsed is None:
        await ws.close(code=1008)
        return
    await _proxy(ws, parsed[0])


@router.websocket("/viser/view/{robot}/{session}/{mode}/program/{program}")
async def viser_program_socket(
    ws: WebSocket, robot: str, session: str, mode: str, program: str
) -> None:
    """The WebSocket of a view page showing a compensated program; refused (before
    accepting) without a live login."""
    parsed = parse_view(f"view/{robot}/{session}/{mode}/program/{program}")
    if parsed is None or parsed[1]:
        await ws.close(code=1008)
        return
    await _proxy(ws, parsed[0])


@router.websocket("/viser")
@router.websocket("/viser/")
async def viser_socket(ws: WebSocket) -> None:
    """The WebSocket of the bare page: the first robot's newest session."""
    await _proxy(ws, ViewPath(None, None, False))


@router.get("/api/v1/viewer/scene", tags=["viewer"])
async def viewer_scene(request: Request, user: CurrentViewer) -> Any:
    """What your browsers' 3D views show now, one entry per open view: the robot and session,
    the error map's quantity and scale, and every node with its kind and point count."""
    got = await _get(_upstream(request.app), "_multical/scene", user_id=user.id)
    if got.status_code != 200:
        raise ProblemError(502, f"the viewer answered {got.status_code}", field="")
    return got.json()


def install(app: FastAPI, settings: Settings) -> None:
    """The proxy's target (None: no viewer; its routes answer 503) and the routes."""
    app.state.viewer = (
        Upstream(settings) if settings.viewer_enabled and settings.viewer_url else None
    )
    app.include_router(router)
