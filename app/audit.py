"""The audit log: approvals, activations, plant policy (levels, schedules, fixtures, rods),
user and token changes (written in the caller's transaction, so an audited change and its
entry commit together)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import AuditEntry, User


def record(
    db: Session,
    actor: User | None,
    action: str,
    entity_type: str,
    entity_id: int | None,
    **details: Any,
) -> None:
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
