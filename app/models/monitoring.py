"""Schedules, alarms and the audit log."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import CheckConstraint, ForeignKey, String
from sqlalchemy.orm import Mapped, mapped_column

from app.models.base import Base, utcnow


class Schedule(Base):
    """When a robot's checks (or other work) fall due: every ``interval_s`` or by ``cron``."""

    __tablename__ = "schedules"
    __table_args__ = (
        CheckConstraint("(interval_s IS NOT NULL) OR (cron IS NOT NULL)", name="interval_or_cron"),
        CheckConstraint("interval_s IS NULL OR interval_s > 0", name="interval_positive"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id", ondelete="CASCADE"), index=True)
    kind: Mapped[str] = mapped_column(String(16), default="check")
    interval_s: Mapped[int | None]
    cron: Mapped[str | None] = mapped_column(String(100))
    enabled: Mapped[bool] = mapped_column(default=True)
    next_due_at: Mapped[dt.datetime | None]
    last_run_at: Mapped[dt.datetime | None]
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class Alarm(Base):
    """raised -> acknowledged -> cleared, with who and when. ``kind``: robot | device."""

    __tablename__ = "alarms"
    __table_args__ = (
        CheckConstraint("level IN ('warning', 'alarm')", name="level"),
        CheckConstraint("state IN ('raised', 'acknowledged', 'cleared')", name="state"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    cell_id: Mapped[int] = mapped_column(ForeignKey("cells.id", ondelete="CASCADE"), index=True)
    robot_id: Mapped[int | None] = mapped_column(ForeignKey("robots.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(16))
    level: Mapped[str] = mapped_column(String(16))
    state: Mapped[str] = mapped_column(String(16), default="raised")
    message: Mapped[str] = mapped_column(String(1000), default="")
    value_mm: Mapped[float | None]
    sets_stop_flag: Mapped[bool] = mapped_column(default=False)
    raised_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    acknowledged_at: Mapped[dt.datetime | None]
    acknowledged_by_id: Mapped[int | None] = mapped_column(
        ForeignKey("users.id", ondelete="SET NULL")
    )
    cleared_at: Mapped[dt.datetime | None]
    cleared_by_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))


class AuditEntry(Base):
    """Approvals, activations, token and user changes: who did what to which row, when."""

    __tablename__ = "audit_log"

    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[dt.datetime] = mapped_column(default=utcnow, index=True)
    actor_user_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    action: Mapped[str] = mapped_column(String(64))
    entity_type: Mapped[str] = mapped_column(String(64))
    entity_id: Mapped[int | None]
    details: Mapped[dict[str, Any]] = mapped_column(default=dict)
