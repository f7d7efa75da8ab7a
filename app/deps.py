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

from app.auth.principal import SAFE_METHODS, Principal, identify, require_gateway, require_user
from app.db import Database
from app.models import Cell, User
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
    return identify(request, db)


PrincipalDep = Annotated[Principal, Depends(get_principal)]


def current_viewer(principal: PrincipalDep) -> User:
    return require_user(principal, "viewer")


def current_operator(principal: PrincipalDep) -> User:
    return require_user(principal, "operator")


def current_admin(principal: PrincipalDep) -> User:
    return require_user(principal, "admin")


def gateway_cell(principal: PrincipalDep) -> Cell:
    return require_gateway(principal)


CurrentViewer = Annotated[User, Depends(current_viewer)]
CurrentOperator = Annotated[User, Depends(current_operator)]
CurrentAdmin = Annotated[User, Depends(current_admin)]
GatewayCell = Annotated[Cell, Depends(gateway_cell)]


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
