"""Who is looking at a page: the login-session cookie's user, or None (pages redirect to
/login). Pages are GETs, so no CSRF check applies here; the API checks it on every write."""

from __future__ import annotations

from sqlalchemy.orm import Session

from app.auth import repository
from app.auth.principal import SESSION_COOKIE
from app.auth.security import token_hash
from app.clock import wall_now
from app.models import User


def cookie_user(db: Session, cookie: str | None) -> User | None:
    """The active user of a live login session, or None."""
    if not cookie:
        return None
    found = repository.user_session(db, token_hash(cookie))
    if found is None:
        return None
    user_session, user = found
    now = wall_now()  # login sessions expire in real seconds (app.clock)
    if user_session.revoked_at is not None or user_session.expires_at <= now:
        return None
    return user if user.is_active else None


__all__ = ["SESSION_COOKIE", "cookie_user"]
