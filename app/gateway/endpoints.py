"""/api/v1/gateway: the contract of design.md, for a cell's gateway token only.

The hot path (issue 20 item 1; measured in docs/benchmarks.md, bench/gateway.py). Each
route is an async endpoint: its caller comes from ``app.deps.GatewayCell`` (the token's
lookup cached for a short TTL, ``app.auth.gateway_cache``: usually no query and no thread
hop), it waits for its database turn in the event loop (``Database.turn``: SQLite's write
lock, a session slot), and then does its whole unit of work in **one** worker thread
(:func:`_unit`): the session, the service call, commit. Before, a sync session dependency,
the principal's dependencies and a sync endpoint took 3-4 thread hops and FastAPI's
dependency solving per request, and every request stamped its token's last use (an UPDATE).
Each route's statements are few and fixed (``app.gateway.repository``; counted in
tests/app/test_query_counts.py): status one SELECT with the pending-work EXISTS, and a read
(no SQLite write lock); heartbeat one UPDATE ... RETURNING that row; next-job one SELECT of
the cell's state, its job and whether a check is due (and, handing out, the UPDATE and the
open targets); readings five. Answers are serialised once, by their own model (``_json``):
the routes return a ``Response``, so FastAPI does not validate them again against
``response_model`` (kept for the OpenAPI document). Bodies are parsed in the unit, after
the credentials are checked.

Most requests do not reach these FastAPI routes: :class:`GatewayRoutes`, a pure-ASGI
dispatcher in front of the router, answers those it finds valid as sent (a cached token, a
valid id, a body its model takes) by the same answer functions (``status_answer`` ...), and
hands everything else on to the routes, which answer as before (refusals included).
"""

from __future__ import annotations

import asyncio
import inspect
import json
import re
from collections.abc import Callable, Coroutine
from concurrent.futures import ThreadPoolExecutor
from contextvars import copy_context
from dataclasses import dataclass
from typing import Annotated, Any, TypeVar

from fastapi import APIRouter, Header, Request, Response, status
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, TypeAdapter, ValidationError
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session
from starlette.datastructures import State
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app import reactions
from app.auth.gateway_cache import GatewayPrincipals
from app.auth.principal import gateway_digest
from app.db import Database
from app.deps import GatewayCell
from app.errors import ProblemError
from app.gateway import service
from app.gateway.schemas import (
    CellStatus,
    FailIn,
    HeartbeatIn,
    IngestOut,
    JobOffer,
    JobState,
    ReadingIn,
)
from app.queue import Queue
from app.schemas import MAX_ID, Id

router = APIRouter(prefix="/api/v1/gateway", tags=["gateway"])
IdempotencyKey = Annotated[
    str,
    Header(
        alias="Idempotency-Key",
        min_length=1,
        max_length=200,
        description="one per batch; a retry with the same key stores nothing twice",
    ),
]
_READINGS = TypeAdapter(list[ReadingIn])
_READINGS_BODY = {
    "required": True,
    "content": {
        "application/json": {"schema": {"type": "array", "items": ReadingIn.model_json_schema()}}
    },
}
_HEARTBEAT_BODY = {
    "required": True,
    "content": {"application/json": {"schema": HeartbeatIn.model_json_schema()}},
}
_HEARTBEAT = TypeAdapter(HeartbeatIn)
T = TypeVar("T")


def _too_many(n: int | str, most: int) -> ProblemError:
    return ProblemError(
        413,
        f"{n} readings; post at most {most} at a time (MULTICAL_MAX_READINGS_PER_POST)",
        field="body",
    )


def _parse(raw: bytes) -> Any:
    try:
        return json.loads(raw.decode("utf-8"))  # not json.loads(bytes): it guesses UTF-16
    except UnicodeDecodeError:
        raise ProblemError(400, "the body is not UTF-8 JSON", field="body") from None
    except json.JSONDecodeError as exc:
        raise RequestValidationError(
            [{"type": "json_invalid", "loc": ("body", exc.pos), "msg": f"JSON: {exc.msg}"}]
        ) from None
    except RecursionError:  # "[[[[..." thousands deep: the parser's recursion limit
        raise ProblemError(
            400, "the body is nested too deeply to be a gateway message", field="body"
        ) from None


def _validate(data: Any, adapter: TypeAdapter[Any] = _READINGS) -> Any:
    try:
        return adapter.validate_python(data)
    except ValidationError as exc:
        errors = [{**e, "loc": ("body", *e["loc"])} for e in exc.errors(include_context=False)]
        raise RequestValidationError(errors) from None


@dataclass(frozen=True)
class Batch:
    """A batch as parsed, or why it was refused; raised by the route only after the caller
    is authenticated (a wrong credential is a 401 whatever the body)."""

    readings: list[ReadingIn]
    refusal: Exception | None = None

    def get(self) -> list[ReadingIn]:
        if self.refusal is not None:
            raise self.refusal
        return self.readings


SMALL_BODY = 64 * 1024  # parsed in the request's one worker thread; larger ones before it


def readings_batch(raw: bytes, most: int) -> Batch:
    """The batch, counted before it is parsed and parsed before it is validated: a batch
    over the limit costs a byte count, not a parse (another cell's heartbeat waited seconds
    behind one: docs/benchmarks.md). Its size was capped, and for a large one the credentials
    checked, before it was read (app.system.limits). Runs in a worker thread."""
    try:
        if raw.count(b'"target_id"') > most:  # each reading names its target once
            raise _too_many("more than " + str(most), most)
        data = _parse(raw)
        if isinstance(data, list) and len(data) > most:
            raise _too_many(len(data), most)
        return Batch(_validate(data))
    except (ProblemError, RequestValidationError) as exc:
        return Batch([], exc)


@dataclass(frozen=True)
class Caller:
    """The cell calling (its id: what the service needs of it; the cell's row is read by the
    route's own query, ``app.gateway.repository``)."""

    id: int


def _json(model: BaseModel, status_code: int = 200) -> Response:
    return Response(model.model_dump_json(), status_code, media_type="application/json")


def _unit(
    database: Database,
    write: bool,
    single: bool,
    cell_id: int,
    work: Callable[[Session, Caller], T],
) -> T:
    """One request's transaction, in one worker thread: ``work``, commit. ``single``: work
    is one statement, atomic on its own, run without a transaction around it (no BEGIN or
    COMMIT: two round trips of PostgreSQL's four; ``Database.statement_session``).

    Run once more if the database connection turned out dead (a PostgreSQL connection used a
    moment ago is not pinged first: ``app.db._install_ping``): every gateway unit may be
    repeated (a heartbeat, status, next-job that offers the same job again, readings under
    their Idempotency-Key, complete and fail that answer as before), even when the commit
    itself was lost on its way back."""
    for attempt in (1, 2):
        db = database.statement_session(write=write) if single else database.session(write=write)
        try:
            out = work(db, Caller(cell_id))
            db.commit()
        except DBAPIError as err:
            db.rollback()
            if attempt == 1 and err.connection_invalidated:
                continue  # the pool is invalidated: the next checkout connects afresh
            raise
        except BaseException:
            db.rollback()
            raise
        finally:
            db.close()
        return out
    raise AssertionError("unreachable")  # pragma: no cover


# The gateway's worker threads (as many as anyio's default pool); the session slots bound how
# many units run at once (``Database.turn``). Threads start when first needed.
_THREADS = ThreadPoolExecutor(max_workers=40, thread_name_prefix="gateway")


async def in_thread(fn: Callable[..., T], *args: Any) -> T:
    """``fn(*args)`` in a worker thread (in a copy of the context), as Starlette's
    ``run_in_threadpool`` does, with less on the way: anyio's hop takes a capacity limiter
    with a checkpoint (one more pass of the event loop) and a cancel scope, ~10 % of a status
    request's CPU in the profile (docs/benchmarks.md). As there, a caller that is cancelled
    waits for ``fn`` to finish before it lets go (its database turn outlives the unit); a unit
    not started yet is not started."""
    done = _THREADS.submit(copy_context().run, fn, *args)
    try:
        return await asyncio.wrap_future(done)
    except asyncio.CancelledError:
        while not done.done():  # running: wait it out, however often we are cancelled
            try:
                await asyncio.wrap_future(done)
            except asyncio.CancelledError:
                pass
            except Exception:  # its own error; we were cancelled first
                pass
        raise


async def _gateway(
    state: State,
    cell_id: int,
    work: Callable[[Session, Caller], T],
    *,
    write: bool = True,
    single: bool = False,
) -> T:
    """Run ``work`` as the request's unit of work (module docstring)."""
    database: Database = state.database
    async with database.turn(write=write):
        return await in_thread(_unit, database, write, single, cell_id, work)


# The routes' answers, one function each, called by the FastAPI endpoints below and by the
# dispatcher (:class:`GatewayRoutes`) alike: the caller checked, the input parsed.


async def next_job_answer(state: State, cell_id: int) -> Response:
    timeout_s = state.settings.heartbeat_timeout_s

    def work(db: Session, me: Caller) -> Response:
        try:
            offer = service.offer(db, me.id, timeout_s)
        except service.NoSuchCell:  # the cell was deleted, and its tokens with it
            raise _gone() from None
        return _json(offer) if offer is not None else Response(status_code=204)

    return await _gateway(state, cell_id, work)


def _key_refusal(idempotency_key: str) -> ProblemError | None:
    if idempotency_key.isascii() and idempotency_key.isprintable():
        return None
    return ProblemError(
        422,
        "use printable ASCII for the Idempotency-Key (e.g. a UUID); header values are "
        "bytes and other characters would not come back as sent",
        field="header.Idempotency-Key",
    )


async def readings_answer(
    state: State,
    cell_id: int,
    job_id: int,
    idempotency_key: str,
    readings: Callable[[], list[ReadingIn]],
) -> Response:
    """``readings()``: the batch, or its refusal raised (in the unit: after the key)."""

    def work(db: Session, me: Caller) -> IngestOut:
        refusal = _key_refusal(idempotency_key)
        if refusal is not None:
            raise refusal
        batch = readings()  # after the credentials
        if not batch:
            raise ProblemError(
                422,
                "post at least one reading (an empty batch would use up its key)",
                field="body",
            )
        return service.ingest(db, me, job_id, idempotency_key, batch)

    out = await _gateway(state, cell_id, work)
    if not out.replayed:
        state.metrics.readings.inc(out.stored)
    return _json(out, status.HTTP_200_OK if out.replayed else status.HTTP_201_CREATED)


async def complete_answer(state: State, cell_id: int, job_id: int) -> Response:
    queue: Queue = state.queue

    def work(db: Session, me: Caller) -> Response:
        job, n = service.complete(db, me, job_id)
        reactions.job_completed(db, queue, job)  # idempotent: a retried complete reacts again
        return _json(JobState(job_id=job.id, state=job.state, n_readings=n))

    return await _gateway(state, cell_id, work)


async def fail_answer(state: State, cell_id: int, job_id: int, body: FailIn) -> Response:
    def work(db: Session, me: Caller) -> Response:
        job, n = service.fail(db, me, job_id, body.reason)
        reactions.job_failed(db, job, body.reason)
        return _json(JobState(job_id=job.id, state=job.state, n_readings=n))

    return await _gateway(state, cell_id, work)


def _status(db: Session, cell_id: int, heartbeat_timeout_s: float) -> Response:
    out = service.status(db, cell_id, heartbeat_timeout_s)
    if out is None:  # the cell was deleted, and its tokens with it
        raise _gone()
    return _json(out)


def _gone() -> ProblemError:
    return ProblemError(401, "unknown or revoked gateway token", field="header.Authorization")


async def status_answer(state: State, cell_id: int) -> Response:
    timeout_s = state.settings.heartbeat_timeout_s
    return await _gateway(
        state, cell_id, lambda db, me: _status(db, me.id, timeout_s), write=False, single=True
    )


async def heartbeat_answer(
    state: State, cell_id: int, heartbeat: Callable[[], HeartbeatIn]
) -> Response:
    """``heartbeat()``: the body, or its refusal raised (in the unit)."""
    timeout_s = state.settings.heartbeat_timeout_s

    def work(db: Session, me: Caller) -> Response:
        body = heartbeat()  # after the credentials
        out = service.heartbeat(db, me.id, body.state, timeout_s, body.plc_link)
        if out is None:  # the cell was deleted, and its tokens with it
            raise _gone()
        return _json(out)

    return await _gateway(state, cell_id, work, single=True)  # one UPDATE ... RETURNING


# The FastAPI routes: what the OpenAPI document describes, and what answers every request the
# dispatcher does not take (a credential not in the cache, input it does not accept as is).


@router.get(
    "/next-job",
    response_model=JobOffer,
    responses={204: {"description": "nothing is due (or the robot is busy)"}},
)
async def next_job(request: Request, caller: GatewayCell) -> Response:
    return await next_job_answer(request.app.state, caller.cell_id)


@router.post(
    "/jobs/{job_id}/readings",
    response_model=IngestOut,
    status_code=201,
    responses={
        200: {
            "model": IngestOut,
            "description": "a retry: what the first post with this key stored",
        }
    },
    openapi_extra={"requestBody": _READINGS_BODY},
)
async def post_readings(
    job_id: Id, request: Request, caller: GatewayCell, idempotency_key: IdempotencyKey
) -> Response:
    raw = await request.body()
    state = request.app.state
    most = state.settings.max_readings_per_post
    # a large batch is parsed before the request's turn (it holds no lock while it parses)
    batch = await in_thread(readings_batch, raw, most) if len(raw) > SMALL_BODY else None
    return await readings_answer(
        state,
        caller.cell_id,
        job_id,
        idempotency_key,
        lambda: (batch or readings_batch(raw, most)).get(),
    )


@router.post("/jobs/{job_id}/complete", response_model=JobState)
async def complete(job_id: Id, request: Request, caller: GatewayCell) -> Response:
    """Every target needs its reading first. A check is then evaluated on the task queue; a
    recalibration's position advances its workflow."""
    return await complete_answer(request.app.state, caller.cell_id, job_id)


@router.post("/jobs/{job_id}/fail", response_model=JobState)
async def fail(job_id: Id, body: FailIn, request: Request, caller: GatewayCell) -> Response:
    return await fail_answer(request.app.state, caller.cell_id, job_id, body)


@router.get("/status", response_model=CellStatus)
async def cell_status(request: Request, caller: GatewayCell) -> Response:
    """The cell's stop flag and alarm level (the PLC reads these). ``robot_state`` is the
    last heartbeat's, or ``unknown`` once that is older than MULTICAL_HEARTBEAT_TIMEOUT_S."""
    return await status_answer(request.app.state, caller.cell_id)


@router.post(
    "/heartbeat", response_model=CellStatus, openapi_extra={"requestBody": _HEARTBEAT_BODY}
)
async def heartbeat(request: Request, caller: GatewayCell) -> Response:
    """The robot's state: idle | busy | fault. Answers with the status."""
    raw = await request.body()
    return await heartbeat_answer(
        request.app.state, caller.cell_id, lambda: _validate(_parse(raw), _HEARTBEAT)
    )


# The dispatcher: the six routes above without FastAPI's request handling.

PREFIX = router.prefix + "/"
_FIXED = {  # path -> (method, route)
    PREFIX + "status": ("GET", "status"),
    PREFIX + "heartbeat": ("POST", "heartbeat"),
    PREFIX + "next-job": ("GET", "next-job"),
}
_JOB_ROUTES = frozenset({"readings", "complete", "fail"})  # all POST
_JOBS = PREFIX + "jobs/"
_ID = re.compile(r"[1-9][0-9]{0,9}")  # what ``Id`` takes from a path, in a form it keeps
_FAIL = TypeAdapter(FailIn)


class _Declined(Exception):
    """The dispatcher does not answer this request: the FastAPI route does, as before."""


class GatewayRoutes:
    """The gateway routes as pure ASGI, in front of FastAPI's router (issue 20 item 1: its
    routing, ``solve_dependencies`` and the exception and exit-stack layers were ~25 % of a
    status request's CPU). Mounted inside our middlewares (``app.main``), so the security
    headers, the metrics and the body limits (``app.system.limits``: the 401 before a body is
    read, the 413s) apply as to every route.

    It answers a request only when it finds it as the FastAPI route would accept it: one of
    the six paths and its method, no ``root_path``, a gateway token the cache holds
    (``app.auth.gateway_cache``), a valid ``job_id``, and a body that its model takes as
    sent (``model_validate_json``; the fail route also its JSON content type; the readings
    post its Idempotency-Key and a count within the limit). Then it calls the route's answer
    function above (the same unit of work, thread hop, statement session and retry) and
    sends that answer. Every other request goes on, untouched (its body replayed), to the
    FastAPI route, which answers it as before, refusals included: a wrong, revoked or
    uncached token, a wrong method or path, an invalid id, header or body get FastAPI's own
    401/403/404/405/422/413 (``tests/app/test_gateway_asgi.py`` runs both on bad input). Only
    what the unit itself raises (a 404 for another cell's job, a 409) is answered here, by
    the app's own exception handlers, as ``ExceptionMiddleware`` would; anything without a
    handler propagates to the server-error layer as before.

    The answer goes out as ``http.response.start`` and ``http.response.body``: ASGI has no
    message that carries both, and uvicorn writes each to the socket as it comes."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app
        self._routed: dict[str, dict[str, Any] | None] = {}  # route -> the router's scope keys
        self.answered = 0  # requests answered here, not by the FastAPI route (tests count)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        path = scope["path"] if scope["type"] == "http" else ""
        if not path.startswith(PREFIX) or scope.get("root_path"):
            await self.app(scope, receive, send)
            return
        found = _FIXED.get(path)
        job_id = 0
        if found is not None:
            method, route = found
        else:
            rest = path[len(_JOBS) :].split("/") if path.startswith(_JOBS) else []
            if len(rest) != 2 or rest[1] not in _JOB_ROUTES or not _ID.fullmatch(rest[0]):
                await self.app(scope, receive, send)
                return
            method, route, job_id = "POST", rest[1], int(rest[0])
            if job_id > MAX_ID:
                await self.app(scope, receive, send)
                return
        if scope["method"] != method:
            await self.app(scope, receive, send)
            return
        request = Request(scope, receive)
        routed = self._routed.get(route)
        cell_id = self._caller(request) if routed is not None else None
        if routed is None or cell_id is None:
            await self.app(scope, receive, send)
            if route not in self._routed:  # the route's first request: the router's scope
                self._learn(route, scope)
            return
        state = scope["app"].state
        messages: list[Message] = []
        answer: Coroutine[Any, Any, Response] | None
        try:
            if route == "status":
                answer = status_answer(state, cell_id)
            elif route == "heartbeat":
                body = _HEARTBEAT.validate_json(await _body(receive, messages, SMALL_BODY))
                answer = heartbeat_answer(state, cell_id, lambda: body)
            elif route == "next-job":
                answer = next_job_answer(state, cell_id)
            elif route == "readings":
                answer = await self._readings(request, state, cell_id, job_id, messages)
            elif route == "complete":
                answer = complete_answer(state, cell_id, job_id)
            else:
                if not _json_content(request):
                    raise _Declined
                fail_body = _FAIL.validate_json(await _body(receive, messages, SMALL_BODY))
                answer = fail_answer(state, cell_id, job_id, fail_body)
        except (_Declined, ValidationError):
            answer = None  # the route answers (outside this handler: no chained traceback)
        if answer is None:
            await self.app(scope, _replay(messages, receive), send)
            return
        self.answered += 1
        scope.update(routed)
        scope["path_params"] = {"job_id": str(job_id)} if job_id else {}
        try:
            response = await answer
        except Exception as exc:
            handler = _handler(scope["app"], exc)
            if handler is None:
                raise
            response = handler(request, exc)
            if inspect.isawaitable(response):
                response = await response
        await send(
            {
                "type": "http.response.start",
                "status": response.status_code,
                "headers": response.raw_headers,
            }
        )
        await send({"type": "http.response.body", "body": response.body})

    def _caller(self, request: Request) -> int | None:
        """The cell of the request's gateway token if the cache holds it (no query)."""
        try:
            digest = gateway_digest(request)
        except ProblemError:
            return None
        if digest is None:
            return None
        principals: GatewayPrincipals = request.app.state.gateway_principals
        hit = principals.get(digest)
        return None if hit is None else hit.cell_id

    def _learn(self, route: str, scope: Scope) -> None:
        """Keep what FastAPI's router put in the scope for this route (``route``, the metrics'
        template, and ``endpoint``), after it answered a request of it; or None (the
        dispatcher stays out) if the router sent the path to another endpoint."""
        if "route" not in scope:  # answered before routing (app.system.limits): next time
            return
        endpoint = scope.get("endpoint")
        ours = getattr(endpoint, "__module__", None) == __name__
        self._routed[route] = {"route": scope["route"], "endpoint": endpoint} if ours else None

    async def _readings(
        self, request: Request, state: State, cell_id: int, job_id: int, messages: list[Message]
    ) -> Coroutine[Any, Any, Response]:
        key = request.headers.get("idempotency-key")
        if key is None or not 1 <= len(key) <= 200 or _key_refusal(key) is not None:
            raise _Declined
        raw = await _body(request.receive, messages)
        most = state.settings.max_readings_per_post
        if raw.count(b'"target_id"') > most:
            raise _Declined
        # a large batch is validated before the request's turn, in a thread (as the route does)
        batch = (
            await in_thread(_READINGS.validate_json, raw)
            if len(raw) > SMALL_BODY
            else _READINGS.validate_json(raw)
        )
        if not batch or len(batch) > most:
            raise _Declined
        return readings_answer(state, cell_id, job_id, key, lambda: batch)


def _json_content(request: Request) -> bool:
    """A content type FastAPI parses as JSON for a model body (the fail route's)."""
    value = request.headers.get("content-type", "")
    return value.split(";", 1)[0].strip().lower() == "application/json"


async def _body(receive: Receive, messages: list[Message], most: int | None = None) -> bytes:
    """The request's body, each message kept in ``messages`` (replayed if declined). Above
    ``most`` bytes declined: the route parses it in its worker thread, off the event loop."""
    chunks = []
    while True:
        message = await receive()
        messages.append(message)
        if message["type"] != "http.request":  # the client went away: the route decides
            raise _Declined
        chunks.append(message.get("body", b""))
        if not message.get("more_body", False):
            body = b"".join(chunks)
            if most is not None and len(body) > most:
                raise _Declined
            return body


def _replay(messages: list[Message], receive: Receive) -> Receive:
    if not messages:
        return receive
    pending = list(messages)

    async def replay() -> Message:
        return pending.pop(0) if pending else await receive()

    return replay


def _handler(app: Any, exc: Exception) -> Callable[[Request, Exception], Any] | None:
    """The app's handler for ``exc`` as ``ExceptionMiddleware`` finds it (by the exception's
    classes; the handler of ``Exception`` is the server-error layer's, left to it)."""
    handlers = app.exception_handlers
    for cls in type(exc).__mro__:
        if cls is Exception:
            return None
        if cls in handlers:
            return handlers[cls]
    return None
