"""Credential lookups by token hash."""

from __future__ import annotations

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.models import ApiToken, Cell, GatewayToken, User, UserSession, utcnow


def user_by_name(db: Session, username: str) -> User | None:
    return db.scalar(select(User).where(User.username == username))


def api_token(db: Session, digest: str) -> tuple[ApiToken, User] | None:
    row = db.execute(
        select(ApiToken, User)
        .join(User, User.id == ApiToken.user_id)
        .where(ApiToken.token_hash == digest)
    ).first()
    return (row[0], row[1]) if row else None


def user_session(db: Session, digest: str) -> tuple[UserSession, User] | None:
    row = db.execute(
        select(UserSession, User)
        .join(User, User.id == UserSession.user_id)
        .where(UserSession.token_hash == digest)
    ).first()
    return (row[0], row[1]) if row else None


def gateway_token(db: Session, digest: str) -> tuple[GatewayToken, Cell] | None:
    row = db.execute(
        select(GatewayToken, Cell)
        .join(Cell, Cell.id == GatewayToken.cell_id)
        .where(GatewayToken.token_hash == digest)
    ).first()
    return (row[0], row[1]) if row else None


def revoke_sessions(db: Session, user_id: int) -> int:
    """End every live login session of the user; how many."""
    now = utcnow()
    result = db.execute(
        update(UserSession)
        .where(UserSession.user_id == user_id, UserSession.revoked_at.is_(None))
        .values(revoked_at=now)
    )
    return int(getattr(result, "rowcount", 0) or 0)


def revoke_api_tokens(db: Session, user_id: int) -> int:
    now = utcnow()
    result = db.execute(
        update(ApiToken)
        .where(ApiToken.user_id == user_id, ApiToken.revoked_at.is_(None))
        .values(revoked_at=now)
    )
    return int(getattr(result, "rowcount", 0) or 0)


def other_active_admins(db: Session, user_id: int) -> list[int]:
    """Ids of the other active admins, their rows locked (PostgreSQL) so that two admins
    demoting each other at once cannot both pass; SQLite serialises writers already."""
    return list(
        db.scalars(
            select(User.id)
            .where(User.role == "admin", User.is_active.is_(True), User.id != user_id)
            .with_for_update()
        )
    )
