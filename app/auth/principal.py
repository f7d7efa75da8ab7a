"""Who is calling: an operator (by bearer token or session cookie) or a cell's gateway.

The role order is viewer < operator < admin. A gateway token is no operator credential and an
operator credential reaches no gateway route. An API token of the "programming" scope reaches
only the routes whose dependency admits that scope (app.deps: an offline-programming
system's compensation, programs and robot reads); a "full" one all its user's role may.
Cookie-authenticated unsafe requests must carry the session's CSRF token in
``X-CSRF-Token`` (bearer requests cannot be forged cross-site).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Any

from fastapi import Request
from sqlalchemy.orm import Session

from app import audit
from app.auth import repository
from app.auth.security import API_PREFIX, GATEWAY_PREFIX, same, token_hash
from app.clock import wall_now as utcnow  # sessions and tokens expire in real seconds
from app.errors import ProblemError
from app.models import ApiToken, Cell, GatewayToken, User

SESSION_COOKIE = "multical_session"
CSRF_COOKIE = "multical_csrf"
CSRF_HEADER = "X-CSRF-Token"
ROLE_RANK = {"viewer": 0, "operator": 1, "admin": 2}
SAFE_METHODS = {"GET", "HEAD", "OPTIONS"}
FULL = ("full",)
SCOPE_REACH = {
    "programming": "compensation (POST /api/v1/robots/{robot_id}/compensate), the compensated "
    "programs' routes and the reads of robots and their parameter versions",
}
_BEARER = {"WWW-Authenticate": "Bearer"}


@dataclass(frozen=True)
class Principal:
    user: User | None = None
    cell: Cell | None = None
    via: str = "none"  # bearer | cookie | gateway | none
    api_token: ApiToken | None = None  # the bearer's API token

    @property
    def scope(self) -> str:
        """What the credential may call: "full" (a login session, a full token) or the
        token's scope."""
        return self.api_token.scope if self.api_token is not None else "full"


@dataclass(frozen=True)
class Acting:
    """A user calling, as a route that runs its units of work apart from the request's
    session carries it: the user's id and the scoped API token it called with."""

    user_id: int
    api_token: dict[str, Any] | None  # audit.token_of's answer

    def user(self, db: Session) -> User:
        """The user, in ``db``, whose audit entries from now on name the scoped token."""
        audit.by_token(db, self.api_token)
        return db.get_one(User, self.user_id)


def _bearer(request: Request) -> str | None:
    header = request.headers.get("Authorization")
    if not header:
        return None
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        raise ProblemError(
            401,
            "use 'Authorization: Bearer <token>'",
            field="header.Authorization",
            headers=_BEARER,
        )
    return token.strip()


def _unauthenticated(detail: str, field: str = "header.Authorization") -> ProblemError:
    return ProblemError(401, detail, field=field, headers=_BEARER)


def _live(expires_at: dt.datetime | None, revoked_at: dt.datetime | None) -> bool:
    now = utcnow()
    return revoked_at is None and (expires_at is None or expires_at > now)


def gateway_digest(request: Request) -> str | None:
    """The SHA-256 of the request's gateway token; None for any other credential or none
    (401 for a malformed Authorization header)."""
    token = _bearer(request)
    if token is None or not token.startswith(GATEWAY_PREFIX):
        return None
    return token_hash(token)


def gateway_token(db: Session, digest: str) -> tuple[GatewayToken, Cell]:
    """The live gateway token of this SHA-256 and its cell, its last use stamped; else 401."""
    found = repository.gateway_token(db, digest)
    if found is None or not _live(None, found[0].revoked_at):
        raise _unauthenticated("unknown or revoked gateway token")
    found[0].last_used_at = utcnow()
    return found


def identify(request: Request, db: Session) -> Principal:
    """The caller, or 401 for credentials that are present but wrong."""
    token = _bearer(request)
    if token is not None:
        digest = token_hash(token)
        if token.startswith(GATEWAY_PREFIX):
            return Principal(cell=gateway_token(db, digest)[1], via="gateway")
        found = repository.api_token(db, digest) if token.startswith(API_PREFIX) else None
        if found is None or not _live(found[0].expires_at, found[0].revoked_at):
            raise _unauthenticated("unknown, expired or revoked API token")
        if not found[1].is_active:
            raise _unauthenticated("this user is deactivated")
        return Principal(user=found[1], via="bearer", api_token=found[0])
    cookie = request.cookies.get(SESSION_COOKIE)
    if cookie:
        found_s = repository.user_session(db, token_hash(cookie))
        if found_s is None or not _live(found_s[0].expires_at, found_s[0].revoked_at):
            raise _unauthenticated("session expired; log in again", f"cookie.{SESSION_COOKIE}")
        if not found_s[1].is_active:
            raise _unauthenticated("this user is deactivated", f"cookie.{SESSION_COOKIE}")
        if request.method not in SAFE_METHODS:
            sent = request.headers.get(CSRF_HEADER, "")
            if not sent or not same(token_hash(sent), found_s[0].csrf_hash):
                raise ProblemError(
                    403,
                    f"a cookie-authenticated {request.method} needs the session's CSRF token "
                    f"in the {CSRF_HEADER} header",
                    field=f"header.{CSRF_HEADER}",
                )
        return Principal(user=found_s[1], via="cookie")
    return Principal()


def require_user(principal: Principal, role: str, scopes: tuple[str, ...] = FULL) -> User:
    """The user calling, with at least ``role``, by a credential of one of ``scopes``."""
    if principal.cell is not None:
        raise ProblemError(
            403,
            "a gateway token reaches only /api/v1/gateway/; use an operator's credentials",
            field="header.Authorization",
        )
    if principal.user is None:
        raise _unauthenticated("credentials required: a bearer token or a login session")
    if principal.scope not in scopes:
        raise ProblemError(
            403,
            f"this API token has the {principal.scope} scope: it may call only "
            f"{SCOPE_REACH[principal.scope]} (docs/authorization.md)",
            field="header.Authorization",
        )
    if ROLE_RANK[principal.user.role] < ROLE_RANK[role]:
        raise ProblemError(
            403,
            f"needs the {role} role; {principal.user.username} is {principal.user.role}",
            field="header.Authorization",
        )
    return principal.user


def require_gateway(principal: Principal) -> Cell:
    if principal.user is not None:
        raise ProblemError(
            403,
            "gateway routes take a cell's gateway token, not an operator's credentials",
            field="header.Authorization",
        )
    if principal.cell is None:
        raise _unauthenticated("a cell's gateway token is required")
    return principal.cell
