"""The audit log: approvals, activations, plant policy (levels, schedules, fixtures, rods),
user and token changes (written in the caller's transaction, so an audited change and its
entry commit together).

An entry names its actor, the user. A change made with a scoped API token (an
offline-programming system's "programming" token) also names that token: its session is
marked with ``by_token`` (app.deps), and every entry it records carries
``details["api_token"]`` = ``{id, name, scope}``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import ApiToken, AuditEntry, User

_TOKEN = "audit.api_token"  # the session's key of the scoped token its entries name


def token_of(token: ApiToken | None) -> dict[str, Any] | None:
    """What an entry records of a scoped API token; None for none or a full one (which acts
    as its user, named as the actor)."""
    if token is None or token.scope == "full":
        return None
    return {"id": token.id, "name": token.name, "scope": token.scope}


def by_token(db: Session, token: dict[str, Any] | None) -> None:
    """The entries ``db`` records from now on name this token (``token_of``'s answer)."""
    if token is not None:
        db.info[_TOKEN] = token


def record(
    db: Session,
    actor: User | None,
    action: str,
    entity_type: str,
    entity_id: int | None,
    **details: Any,
) -> None:
    if _TOKEN in db.info:
        details = {**details, "api_token": db.info[_TOKEN]}
    db.add(
        AuditEntry(
            actor_user_id=actor.id if actor else None,
            action=action,
            entity_type=entity_type,
            entity_id=entity_id,
            details=details,
        )
    )


def apply_changes(obj: object, values: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Set ``values`` on ``obj``; returns those that changed as ``{name: {"old", "new"}}``
    (what an audit entry of a change records)."""
    changed: dict[str, dict[str, Any]] = {}
    for name, new in values.items():
        old = getattr(obj, name)
        if old != new:
            changed[name] = {"old": old, "new": new}
            setattr(obj, name, new)
    return changed


def entries(
    db: Session, entity_type: str, entity_id: int, actions: Sequence[str], limit: int = 20
) -> list[tuple[AuditEntry, str | None]]:
    """The latest entries of these actions on one row, newest first, with the actor's name."""
    rows = db.execute(
        select(AuditEntry, User.username)
        .outerjoin(User, User.id == AuditEntry.actor_user_id)
        .where(
            AuditEntry.entity_type == entity_type,
            AuditEntry.entity_id == entity_id,
            AuditEntry.action.in_(actions),
        )
        .order_by(AuditEntry.id.desc())
        .limit(limit)
    )
    return [(entry, name) for entry, name in rows]
