"""/api/v1/auth (login is open), /api/v1/users (admin), /api/v1/tokens, gateway tokens."""

from __future__ import annotations

import datetime as dt
from typing import Annotated

from fastapi import APIRouter, Query, Request, Response, status
from starlette.concurrency import run_in_threadpool

from app.auth import passwords, ratelimit, repository, service
from app.auth.gateway_cache import GatewayPrincipals
from app.auth.principal import CSRF_COOKIE, SESSION_COOKIE
from app.auth.schemas import (
    ApiTokenCreated,
    ApiTokenOut,
    GatewayTokenCreate,
    GatewayTokenCreated,
    GatewayTokenOut,
    LoginIn,
    LoginOut,
    TokenCreate,
    UserCreate,
    UserOut,
    UserUpdate,
)
from app.clock import wall_now as utcnow  # sessions and tokens expire in real seconds
from app.db import Database, unit_of_work
from app.deps import CurrentAdmin, CurrentViewer, PageDep, SessionDep
from app.errors import ProblemError
from app.models import ApiToken, GatewayToken, User
from app.pagination import Page, paginate
from app.schemas import Id
from app.settings import Settings

router = APIRouter(prefix="/api/v1")


@router.post("/auth/login", tags=["auth"], response_model=LoginOut)
async def login(body: LoginIn, request: Request, response: Response) -> LoginOut:
    """Open. Sets an HttpOnly session cookie and a readable CSRF cookie; scripts use tokens.
    Failed logins slow the next attempts (429 with Retry-After, at most
    MULTICAL_LOGIN_MAX_DELAY_S), never lock anyone out; a browser the user logged in from
    before is slowed by its own failures only (the device cookie: app.auth.ratelimit).

    Three steps, so that the password hash (argon2: a few hundred ms of CPU) holds neither a
    connection nor SQLite's write lock, which every gateway call of every cell needs: the
    user is read in a read session, the password checked on a worker thread outside any
    session, and only then a writing session records the new login session."""
    settings: Settings = request.app.state.settings
    database: Database = request.app.state.database
    throttle = ratelimit.for_app(request.app)
    attempt = throttle.attempt(
        body.username,
        ratelimit.client_address(request),
        request.cookies.get(ratelimit.DEVICE_COOKIE),
    )
    await run_in_threadpool(throttle.check, attempt)
    async with database.turn(write=False):
        candidate = await run_in_threadpool(_login_candidate, database, body.username)
    try:
        if not await run_in_threadpool(service.password_matches, candidate, body.password):
            raise ProblemError(401, "wrong username or password", field="body.password")
        async with database.turn(write=True):
            user, secret, csrf = await run_in_threadpool(
                _start_session, database, candidate, settings.session_lifetime_s
            )
    except ProblemError as exc:
        if exc.status == 401:
            await run_in_threadpool(throttle.failed, attempt)
        raise
    device = await run_in_threadpool(throttle.succeeded, attempt)
    response.set_cookie(
        ratelimit.DEVICE_COOKIE,
        device,
        max_age=ratelimit.DEVICE_COOKIE_MAX_AGE_S,
        path=ratelimit.DEVICE_COOKIE_PATH,
        secure=settings.session_cookie_secure,
        httponly=True,
        samesite="strict",
    )
    common = {
        "max_age": settings.session_lifetime_s,
        "samesite": "lax",
        "secure": settings.session_cookie_secure,
        "path": "/",
    }
    response.set_cookie(SESSION_COOKIE, secret, httponly=True, **common)  # type: ignore[arg-type]
    response.set_cookie(CSRF_COOKIE, csrf, httponly=False, **common)  # type: ignore[arg-type]
    expires = utcnow() + dt.timedelta(seconds=settings.session_lifetime_s)
    return LoginOut(user=UserOut.model_validate(user), csrf_token=csrf, expires_at=expires)


def _login_candidate(database: Database, username: str) -> service.LoginCandidate:
    with database.session(write=False) as db:
        return service.login_candidate(db, username)


def _start_session(
    database: Database, candidate: service.LoginCandidate, lifetime_s: int
) -> tuple[User, str, str]:
    with unit_of_work(database) as db:
        return service.start_session(db, candidate, lifetime_s)


@router.post("/auth/logout", tags=["auth"], status_code=status.HTTP_204_NO_CONTENT)
def logout(db: SessionDep, user: CurrentViewer, request: Request, response: Response) -> None:
    service.logout(db, request.cookies.get(SESSION_COOKIE))
    response.delete_cookie(SESSION_COOKIE, path="/")
    response.delete_cookie(CSRF_COOKIE, path="/")


@router.get("/auth/me", tags=["auth"], response_model=UserOut)
def me(user: CurrentViewer) -> User:
    return user


@router.get("/users", tags=["users"], response_model=Page[UserOut])
def list_users(db: SessionDep, admin: CurrentAdmin, page: PageDep) -> dict[str, object]:
    return paginate(db, repository.users_listing(), page.limit, page.offset)


@router.post("/users", tags=["users"], response_model=UserOut, status_code=201)
def create_user(body: UserCreate, db: SessionDep, admin: CurrentAdmin) -> User:
    """The password must not be guessable (app/auth/passwords.py: common passwords, words,
    the username; 422 naming body.password with a hint)."""
    passwords.require_strong(body.password, body.username)
    return service.create_user(db, body.username, body.password, body.role, admin)


@router.get("/users/{user_id}", tags=["users"], response_model=UserOut)
def get_user(user_id: Id, db: SessionDep, admin: CurrentAdmin) -> User:
    return repository.get_user(db, user_id)


@router.patch("/users/{user_id}", tags=["users"], response_model=UserOut)
def update_user(user_id: Id, body: UserUpdate, db: SessionDep, admin: CurrentAdmin) -> User:
    """A new password ends the user's login sessions; ``revoke_api_tokens`` revokes their
    API tokens too. The last active admin cannot be demoted or deactivated (409)."""
    user = repository.get_user(db, user_id)
    if body.password is not None:
        passwords.require_strong(body.password, user.username)
    return service.update_user(
        db,
        user,
        admin,
        role=body.role,
        is_active=body.is_active,
        password=body.password,
        revoke_api_tokens=body.revoke_api_tokens,
    )


@router.get("/tokens", tags=["tokens"], response_model=Page[ApiTokenOut])
def list_api_tokens(
    db: SessionDep,
    user: CurrentViewer,
    page: PageDep,
    all_users: Annotated[bool, Query(description="admins: every user's tokens")] = False,
) -> dict[str, object]:
    every = all_users and user.role == "admin"
    stmt = repository.api_tokens_listing(None if every else user.id)
    return paginate(db, stmt, page.limit, page.offset)


@router.post("/tokens", tags=["tokens"], response_model=ApiTokenCreated, status_code=201)
def create_api_token(body: TokenCreate, db: SessionDep, user: CurrentViewer) -> ApiTokenCreated:
    """A bearer token acting as you (with your role). ``scope: "programming"`` (operators and
    admins; 403 for a viewer) makes one for an offline-programming system: it reaches only
    compensation, the programs routes and the robot reads (docs/authorization.md)."""
    token, secret = service.create_api_token(
        db, user, body.name, body.expires_in_s, user, body.scope
    )
    return ApiTokenCreated(**ApiTokenOut.model_validate(token).model_dump(), token=secret)


@router.delete("/tokens/{token_id}", tags=["tokens"], response_model=ApiTokenOut)
def revoke_api_token(token_id: Id, db: SessionDep, user: CurrentViewer) -> ApiToken:
    return service.revoke_api_token(db, token_id, user)


@router.get(
    "/cells/{cell_id}/gateway-tokens", tags=["tokens"], response_model=Page[GatewayTokenOut]
)
def list_gateway_tokens(
    cell_id: Id, db: SessionDep, admin: CurrentAdmin, page: PageDep
) -> dict[str, object]:
    repository.get_cell(db, cell_id)
    return paginate(db, repository.gateway_tokens_listing(cell_id), page.limit, page.offset)


@router.post(
    "/cells/{cell_id}/gateway-tokens",
    tags=["tokens"],
    response_model=GatewayTokenCreated,
    status_code=201,
)
def create_gateway_token(
    cell_id: Id, body: GatewayTokenCreate, db: SessionDep, admin: CurrentAdmin
) -> GatewayTokenCreated:
    cell = repository.get_cell(db, cell_id)
    token, secret = service.create_gateway_token(db, cell, body.name, admin)
    return GatewayTokenCreated(**GatewayTokenOut.model_validate(token).model_dump(), token=secret)


@router.delete("/gateway-tokens/{token_id}", tags=["tokens"], response_model=GatewayTokenOut)
def revoke_gateway_token(
    token_id: Id, db: SessionDep, admin: CurrentAdmin, request: Request
) -> GatewayToken:
    """Refused from the next request on in this process (its cached lookup is dropped when
    this commits); in other API processes within MULTICAL_AUTH_CACHE_TTL_S
    (app.auth.gateway_cache)."""
    principals: GatewayPrincipals = request.app.state.gateway_principals
    principals.forget_when_committed(db)
    return service.revoke_gateway_token(db, token_id, admin)
