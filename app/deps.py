"""Dependency aliases, in one place.

The request owns the transaction: ``SessionDep`` yields a session and commits when the path
operation returns (before the response is sent: ``scope="function"``), or rolls back if it
raises. Writing requests on SQLite take the write lock at BEGIN (see ``app.db``).
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Iterator
from typing import Annotated

from fastapi import Depends, Query, Request
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app import audit
from app.auth.gateway_cache import GatewayCaller, GatewayPrincipals
from app.auth.principal import (
    SAFE_METHODS,
    Acting,
    Principal,
    gateway_digest,
    gateway_token,
    identify,
    require_gateway,
    require_user,
)
from app.db import Database, unit_of_work
from app.models import User
from app.queue import Queue
from app.schemas import MAX_ID
from app.settings import Settings


def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def writes(request: Request) -> bool:
    """Unsafe methods write; so does every gateway call (next-job hands out the job, and each
    call stamps its token's last use), so on SQLite they take the write lock at BEGIN."""
    return request.method not in SAFE_METHODS or request.url.path.startswith("/api/v1/gateway/")


async def write_turn(request: Request) -> AsyncIterator[None]:
    """Requests queue here before taking a connection: SQLite writers for the write lock, and
    every request for a session slot (no more sessions than pooled connections; see app.db)."""
    database: Database = request.app.state.database
    async with database.turn(write=writes(request)):
        yield


def get_session(
    request: Request, _turn: Annotated[None, Depends(write_turn, scope="function")]
) -> Iterator[Session]:
    database: Database = request.app.state.database
    session = database.session(write=writes(request))
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session, scope="function")]


def get_principal(request: Request, db: SessionDep) -> Principal:
    """The caller; the request's audit entries name its API token if that is scoped."""
    principal = identify(request, db)
    audit.by_token(db, audit.token_of(principal.api_token))
    return principal


PrincipalDep = Annotated[Principal, Depends(get_principal)]


def current_viewer(principal: PrincipalDep) -> User:
    return require_user(principal, "viewer")


def current_operator(principal: PrincipalDep) -> User:
    return require_user(principal, "operator")


def current_admin(principal: PrincipalDep) -> User:
    return require_user(principal, "admin")


# The dependencies above refuse a scoped API token (403 naming its scope). The routes an
# offline-programming system calls declare one of these instead, which also take a
# "programming" token (whose user needs the role all the same).
PROGRAMMING = ("full", "programming")


def current_reader(principal: PrincipalDep) -> User:
    """A viewer, or a programming token: the reads an offline-programming system needs to
    choose a robot and a parameter version, and its programs."""
    return require_user(principal, "viewer", PROGRAMMING)


def current_programmer(principal: PrincipalDep) -> User:
    """An operator, or a programming token of an operator or admin."""
    return require_user(principal, "operator", PROGRAMMING)


async def operator_apart(request: Request) -> User:
    """The operator calling, checked as ``CurrentOperator`` checks, in a read session of its
    own that is closed before the route runs: for a route that does slow work first (parsing
    an upload) and then opens its own write unit, so that no session, connection or write
    lock is held meanwhile."""
    database: Database = request.app.state.database
    async with database.turn(write=False):
        return await run_in_threadpool(_operator_apart, database, request)


def _operator_apart(database: Database, request: Request) -> User:
    with database.session(write=False) as db:  # closed unwritten (identify stamps nothing
        return require_user(identify(request, db), "operator")  # for an operator's token)


async def programmer_apart(request: Request) -> Acting:
    """``current_programmer``, checked apart as ``operator_apart`` checks: the user and the
    scoped token its units of work audit (``Acting.user``)."""
    database: Database = request.app.state.database
    async with database.turn(write=False):
        return await run_in_threadpool(_programmer_apart, database, request)


def _programmer_apart(database: Database, request: Request) -> Acting:
    with database.session(write=False) as db:
        principal = identify(request, db)
        user = require_user(principal, "operator", PROGRAMMING)
        return Acting(user.id, audit.token_of(principal.api_token))


async def gateway_cell(request: Request) -> GatewayCaller:
    """The gateway routes' caller, refused as ``require_gateway`` refuses (401, 403), before
    anything else of the request is looked at. The token's lookup (and the stamp of its last
    use) is cached for MULTICAL_AUTH_CACHE_TTL_S (``app.auth.gateway_cache``), so a gateway's
    request usually costs no query and no thread hop here; the route's one unit of work loads
    the cell if it needs it (``app.gateway.endpoints``)."""
    principals: GatewayPrincipals = request.app.state.gateway_principals
    digest = gateway_digest(request)  # 401 for a malformed Authorization header
    if digest is None:  # no gateway token: refused (401, or 403 for an operator's), as before
        await run_in_threadpool(_refuse_as_gateway, request)
        raise AssertionError("refused above")  # pragma: no cover
    hit = principals.get(digest)
    if hit is not None:
        return GatewayCaller(hit.cell_id)
    database: Database = request.app.state.database
    generation = principals.generation  # before the token is read (gateway_cache)
    async with database.turn(write=True):  # the last use is stamped
        cell_id, token_id = await run_in_threadpool(_look_up_gateway, database, digest)
    principals.put(digest, cell_id, token_id, generation)
    return GatewayCaller(cell_id)


def _look_up_gateway(database: Database, digest: str) -> tuple[int, int]:
    with unit_of_work(database) as db:
        token, cell = gateway_token(db, digest)  # 401 unless live
        return cell.id, token.id


def _refuse_as_gateway(request: Request) -> None:
    """Raise what ``require_gateway`` answers to credentials that are no gateway token."""
    database: Database = request.app.state.database
    with database.session(write=False) as db:
        cell = require_gateway(identify(request, db))
    raise AssertionError(f"cell {cell.id} without a gateway token")  # pragma: no cover


CurrentViewer = Annotated[User, Depends(current_viewer)]
CurrentOperator = Annotated[User, Depends(current_operator)]
CurrentAdmin = Annotated[User, Depends(current_admin)]
CurrentOperatorApart = Annotated[User, Depends(operator_apart)]
CurrentReader = Annotated[User, Depends(current_reader)]
CurrentProgrammer = Annotated[User, Depends(current_programmer)]
CurrentProgrammerApart = Annotated[Acting, Depends(programmer_apart)]
GatewayCell = Annotated[GatewayCaller, Depends(gateway_cell)]


class PageParams:
    def __init__(
        self,
        limit: Annotated[int, Query(ge=1, le=500, description="items per page")] = 50,
        offset: Annotated[int, Query(ge=0, le=MAX_ID, description="items to skip")] = 0,
    ) -> None:
        self.limit, self.offset = limit, offset


PageDep = Annotated[PageParams, Depends()]


def get_queue(request: Request) -> Queue:
    queue: Queue = request.app.state.queue
    return queue


QueueDep = Annotated[Queue, Depends(get_queue)]
