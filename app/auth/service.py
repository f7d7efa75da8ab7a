"""Users, logins and tokens. Receives the session; never commits."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app import audit
from app.auth import repository
from app.auth.principal import ROLE_RANK
from app.auth.security import (
    API_PREFIX,
    GATEWAY_PREFIX,
    SESSION_PREFIX,
    display_prefix,
    hash_password,
    new_token,
    token_hash,
    verify_password,
)
from app.clock import wall_now as utcnow  # sessions and tokens expire in real seconds
from app.errors import ProblemError, not_found
from app.models import ApiToken, Cell, GatewayToken, User, UserSession


def create_user(db: Session, username: str, password: str, role: str, actor: User | None) -> User:
    user = User(username=username, password_hash=hash_password(password), role=role)
    db.add(user)
    try:
        with db.begin_nested():
            db.flush()
    except IntegrityError:
        raise ProblemError(
            409, f"user {username!r} exists already", field="body.username"
        ) from None
    audit.record(db, actor, "user.create", "user", user.id, username=username, role=role)
    return user


def update_user(
    db: Session,
    user: User,
    actor: User,
    *,
    role: str | None,
    is_active: bool | None,
    password: str | None,
    revoke_api_tokens: bool = False,
) -> User:
    """A password change ends the user's login sessions (the cookie of whoever knew the old
    password stops working); API tokens stay unless ``revoke_api_tokens`` (they are separate
    credentials, made for scripts, listed and revocable one by one: docs/operations.md)."""
    changes: dict[str, object] = {}
    losing_admin = (
        user.role == "admin"
        and user.is_active
        and ((role is not None and role != "admin") or is_active is False)
    )
    if losing_admin and not repository.other_active_admins(db, user.id):
        raise ProblemError(
            409,
            f"{user.username} is the last active admin; make another admin first",
            field="body.role" if role is not None and role != "admin" else "body.is_active",
        )
    if role is not None and role != user.role:
        changes["role"] = [user.role, role]
        user.role = role
    if is_active is not None and is_active != user.is_active:
        changes["is_active"] = is_active
        user.is_active = is_active
    if password is not None:
        user.password_hash = hash_password(password)
        changes["password"] = "changed"
        changes["sessions_ended"] = repository.revoke_sessions(db, user.id)
    if revoke_api_tokens:
        changes["api_tokens_revoked"] = repository.revoke_api_tokens(db, user.id)
    if changes:
        audit.record(db, actor, "user.update", "user", user.id, **changes)
    return user


@dataclass(frozen=True)
class LoginCandidate:
    """Who a login names, read before its password is checked: the user's id and password
    hash (None and None for a username nobody has)."""

    user_id: int | None
    password_hash: str | None


def login_candidate(db: Session, username: str) -> LoginCandidate:
    user = repository.user_by_name(db, username)
    return LoginCandidate(user.id, user.password_hash) if user else LoginCandidate(None, None)


def password_matches(candidate: LoginCandidate, password: str) -> bool:
    """The argon2 verification (a dummy hash for an unknown user: the same cost, so timing
    does not tell which usernames exist). Needs no session: the caller runs it outside one,
    so a hash's CPU time never holds a connection or SQLite's write lock."""
    matches = verify_password(candidate.password_hash, password)
    return matches and candidate.user_id is not None


def start_session(db: Session, candidate: LoginCandidate, lifetime_s: int) -> tuple[User, str, str]:
    """(user, session secret, csrf secret) for a candidate whose password matched, or 401: the
    user is gone, deactivated, or had its password changed since it was read."""
    user = db.get(User, candidate.user_id) if candidate.user_id is not None else None
    if user is None or user.password_hash != candidate.password_hash:
        raise ProblemError(401, "wrong username or password", field="body.password")
    if not user.is_active:
        raise ProblemError(401, "this user is deactivated", field="body.username")
    secret, csrf = new_token(SESSION_PREFIX), new_token("")
    db.add(
        UserSession(
            user_id=user.id,
            token_hash=token_hash(secret),
            csrf_hash=token_hash(csrf),
            expires_at=utcnow() + dt.timedelta(seconds=lifetime_s),
        )
    )
    return user, secret, csrf


def login(db: Session, username: str, password: str, lifetime_s: int) -> tuple[User, str, str]:
    """The three steps in one session (tools and tests). The API's login runs them apart, the
    password check outside any session (app.auth.endpoints)."""
    candidate = login_candidate(db, username)
    if not password_matches(candidate, password):
        raise ProblemError(401, "wrong username or password", field="body.password")
    return start_session(db, candidate, lifetime_s)


def logout(db: Session, session_secret: str | None) -> None:
    if not session_secret:
        return
    found = repository.user_session(db, token_hash(session_secret))
    if found:
        found[0].revoked_at = utcnow()


def create_api_token(
    db: Session,
    user: User,
    name: str,
    expires_in_s: int | None,
    actor: User | None,
    scope: str = "full",
) -> tuple[ApiToken, str]:
    """A programming-scope token is an operator's or an admin's (403 for a viewer's)."""
    if scope == "programming" and ROLE_RANK[user.role] < ROLE_RANK["operator"]:
        raise ProblemError(
            403,
            f"a programming token acts with the operator role; {user.username} is {user.role}",
            field="body.scope",
        )
    secret = new_token(API_PREFIX)
    expires = utcnow() + dt.timedelta(seconds=expires_in_s) if expires_in_s else None
    token = ApiToken(
        user_id=user.id,
        name=name,
        token_hash=token_hash(secret),
        prefix=display_prefix(secret),
        scope=scope,
        expires_at=expires,
    )
    db.add(token)
    db.flush()
    audit.record(
        db,
        actor,
        "api_token.create",
        "api_token",
        token.id,
        user_id=user.id,
        name=name,
        scope=scope,
    )
    return token, secret


def revoke_api_token(db: Session, token_id: int, actor: User) -> ApiToken:
    token = db.get(ApiToken, token_id)
    if token is None or (token.user_id != actor.id and actor.role != "admin"):
        raise not_found(f"API token {token_id}", "path.token_id")
    if token.revoked_at is None:
        token.revoked_at = utcnow()
        audit.record(db, actor, "api_token.revoke", "api_token", token.id, user_id=token.user_id)
    return token


def create_gateway_token(
    db: Session, cell: Cell, name: str, actor: User | None
) -> tuple[GatewayToken, str]:
    secret = new_token(GATEWAY_PREFIX)
    token = GatewayToken(
        cell_id=cell.id,
        name=name,
        token_hash=token_hash(secret),
        prefix=display_prefix(secret),
        created_by_id=actor.id if actor else None,
    )
    db.add(token)
    db.flush()
    audit.record(
        db, actor, "gateway_token.create", "gateway_token", token.id, cell_id=cell.id, name=name
    )
    return token, secret


def revoke_gateway_token(db: Session, token_id: int, actor: User) -> GatewayToken:
    token = db.get(GatewayToken, token_id)
    if token is None:
        raise not_found(f"gateway token {token_id}", "path.token_id")
    if token.revoked_at is None:
        token.revoked_at = utcnow()
        audit.record(
            db, actor, "gateway_token.revoke", "gateway_token", token.id, cell_id=token.cell_id
        )
    return token
