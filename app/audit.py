"""The audit log: approvals, activations, user and token changes (written in the caller's
transaction, so an audited change and its entry commit together)."""

from __future__ import annotations

from typing import Any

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
