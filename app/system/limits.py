"""Request bodies: who may send one, and how large (pure ASGI middleware, before the app).

In this order, each refusal sent before a byte of the body is read:

1. A request with a body to a route that needs credentials, carrying none (no
   ``Authorization`` header, no session cookie): 401.
2. A body that may be large (declared above ``AUTH_FIRST_BYTES``, or chunked) to a route that
   needs credentials: the credentials are checked, in a short session of their own (the
   same check as the routes' dependencies), and a 401/403 is answered unread. Small bodies
   are read first and checked by the route as before (cheap either way, and the hot path
   keeps one lookup per request).
3. A declared ``Content-Length`` above the route's limit: 413 naming it. The limit is
   ``MULTICAL_MAX_BODY_BYTES`` (16 MiB); for the gateway's readings route
   ``MULTICAL_MAX_READINGS_PER_POST`` x ``READING_BYTES_MAX`` (10 000 x 1 KiB) when smaller:
   a batch of at most that many readings never needs more; for the routes open without
   credentials (the login above all) ``OPEN_BODY_BYTES`` (16 KiB): anyone can send those a
   body, and a login's is a few hundred bytes (its longest password, every character
   written as a JSON escape, still fits), so nobody gets the service to read and parse
   megabytes on their behalf.

Then the body is read, counted as it arrives (a chunked one is refused as soon as it passes
the limit) and handed on whole. The readings route counts its readings before parsing them
(app/gateway/endpoints.py).
"""

from __future__ import annotations

import re
from collections.abc import Collection
from typing import Any

from fastapi import FastAPI, Request
from starlette.concurrency import run_in_threadpool
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.auth.principal import SESSION_COOKIE, identify
from app.db import Database
from app.errors import ProblemError, problem_response

READING_BYTES_MAX = 1024  # one reading's JSON, generously (a typical one is ~200 bytes)
OPEN_BODY_BYTES = 16 * 1024
AUTH_FIRST_BYTES = 64 * 1024
READINGS_PATH = re.compile(r"/api/v1/gateway/jobs/[^/]+/readings")
_BEARER = {"WWW-Authenticate": "Bearer"}


class BodyLimit:
    def __init__(
        self, app: ASGIApp, max_bytes: int, max_readings: int, open_paths: Collection[str]
    ) -> None:
        self.app, self.max_bytes, self.open_paths = app, max_bytes, frozenset(open_paths)
        self.max_readings_bytes = min(max_bytes, max_readings * READING_BYTES_MAX)

    def limit(self, path: str) -> tuple[int, str]:
        if path in self.open_paths and self.max_bytes > OPEN_BODY_BYTES:
            return OPEN_BODY_BYTES, "routes open without credentials, such as the login"
        if READINGS_PATH.fullmatch(path) and self.max_readings_bytes < self.max_bytes:
            return self.max_readings_bytes, (
                "MULTICAL_MAX_READINGS_PER_POST x 1 KiB per reading, for the readings route"
            )
        return self.max_bytes, "MULTICAL_MAX_BODY_BYTES"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        refusal = await self._refusal_before_reading(scope)
        if refusal is not None:
            await refusal(scope, receive, send)
            return
        max_bytes, name = self.limit(scope["path"])
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                await self.app(scope, _replay([message]), send)
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > max_bytes:
                await _too_large(scope, "larger", max_bytes, name)(scope, receive, send)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        await self.app(scope, _replay([{"type": "http.request", "body": body}], receive), send)

    async def _refusal_before_reading(self, scope: Scope) -> Any:
        headers = dict(scope["headers"])
        declared = headers.get(b"content-length")
        chunked = b"chunked" in headers.get(b"transfer-encoding", b"").lower()
        size = int(declared) if declared is not None and declared.isdigit() else None
        if not chunked and not size:
            return None  # no body
        guarded = scope["path"] not in self.open_paths
        request = Request(scope)
        if guarded and not _has_credentials(request):
            return _problem(
                scope,
                ProblemError(
                    401,
                    "credentials required: a bearer token or a login session "
                    "(refused before the body was read)",
                    field="header.Authorization",
                    headers=_BEARER,
                ),
            )
        if guarded and (chunked or (size or 0) > AUTH_FIRST_BYTES):
            try:
                await _authenticate(request)
            except ProblemError as exc:
                return _problem(scope, exc)
        max_bytes, name = self.limit(scope["path"])
        if size is not None and size > max_bytes:
            return _too_large(scope, f"{size} bytes", max_bytes, name)
        return None


def _has_credentials(request: Request) -> bool:
    return bool(request.headers.get("authorization") or request.cookies.get(SESSION_COOKIE))


async def _authenticate(request: Request) -> None:
    """The routes' own check (app.auth.principal.identify), in a read session of its own
    that holds no write lock and is closed before the body is read."""
    database: Database = request.app.state.database
    async with database.turn(write=False):
        await run_in_threadpool(_identify, database, request)


def _identify(database: Database, request: Request) -> None:
    with database.session(write=False) as db:
        principal = identify(request, db)
        db.rollback()  # identify stamps a gateway token's last use; the route does that
    if principal.user is None and principal.cell is None:
        raise ProblemError(
            401, "credentials required: a bearer token or a login session", field="request"
        )


def _problem(scope: Scope, exc: ProblemError) -> Any:
    return problem_response(
        exc.status,
        exc.detail,
        exc.field,
        title=exc.title,
        type_=exc.type,
        headers=exc.headers,
        instance=scope.get("path"),
    )


def _too_large(scope: Scope, what: str, max_bytes: int, name: str) -> Any:
    return problem_response(
        413,
        f"the request body is {what}; the limit is {max_bytes} bytes ({name})",
        "body",
        instance=scope.get("path"),
    )


def _replay(messages: list[Message], then: Receive | None = None) -> Receive:
    """A receive() that hands out ``messages`` first, then waits on ``then`` (disconnects)."""
    pending = list(messages)

    async def receive() -> Message:
        if pending:
            return pending.pop(0)
        if then is None:
            return {"type": "http.disconnect"}
        return await then()

    return receive


def install(app: FastAPI, max_bytes: int, max_readings: int, open_paths: Collection[str]) -> None:
    app.add_middleware(
        BodyLimit, max_bytes=max_bytes, max_readings=max_readings, open_paths=open_paths
    )
