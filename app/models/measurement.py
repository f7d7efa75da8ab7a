"""Measurement sessions (check | calibration | validation) and their readings."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import CheckConstraint, ForeignKey, String, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from app.models.base import Base, utcnow

SESSION_KINDS = ("check", "calibration", "validation")


class MeasurementSession(Base):
    """A set of readings with the setup they were taken with. ``setup`` snapshots robot, rod
    and fixture in multical.session/1 shape, so later edits of the cell do not rewrite history."""

    __tablename__ = "measurement_sessions"
    __table_args__ = (
        CheckConstraint("kind IN ('check', 'calibration', 'validation')", name="kind"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    cell_id: Mapped[int] = mapped_column(ForeignKey("cells.id", ondelete="CASCADE"), index=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id", ondelete="CASCADE"), index=True)
    rod_id: Mapped[int | None] = mapped_column(ForeignKey("rods.id", ondelete="SET NULL"))
    fixture_id: Mapped[int | None] = mapped_column(ForeignKey("fixtures.id", ondelete="SET NULL"))
    kind: Mapped[str] = mapped_column(String(16))
    source: Mapped[str] = mapped_column(String(16), default="gateway")  # gateway | upload
    setup: Mapped[dict[str, Any]]
    note: Mapped[str] = mapped_column(String(1000), default="")
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    created_by_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))


class Reading(Base):
    """One reading: joints as reached (deg), the three sensors' displacements (mm, along W).
    A job's target is read once (unique job_id, target_id; uploads have neither)."""

    __tablename__ = "readings"
    __table_args__ = (UniqueConstraint("job_id", "target_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(
        ForeignKey("measurement_sessions.id", ondelete="CASCADE"), index=True
    )
    job_id: Mapped[int | None] = mapped_column(
        ForeignKey("jobs.id", ondelete="SET NULL"), index=True
    )
    target_id: Mapped[int | None] = mapped_column(ForeignKey("job_targets.id", ondelete="SET NULL"))
    batch_id: Mapped[int | None] = mapped_column(
        ForeignKey("ingest_batches.id", ondelete="CASCADE"), index=True
    )
    position: Mapped[int]
    joints_deg: Mapped[list[Any]]
    displacement_mm: Mapped[list[Any]]
    measured_at: Mapped[dt.datetime | None]
    received_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
