"""Credential lookups by token hash."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import ApiToken, Cell, GatewayToken, User, UserSession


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
