"""Compensated artefacts: a target set or a controller program, compensated with one
parameter version of its robot."""

from __future__ import annotations

import datetime as dt

from sqlalchemy import CheckConstraint, ForeignKey, String, Text
from sqlalchemy.orm import Mapped, mapped_column

from app.models.base import Base, utcnow

PROGRAM_KINDS = ("targets", "rapid", "krl", "urscript")


class CompensatedProgram(Base):
    """What was compensated (``source``, as given: for ``targets`` the canonical JSON of the
    targets), with which parameter version, and the outcome (``compensated``: for
    ``targets`` the JSON of the per-target answers, for a controller program its rewritten
    text). It is *stale* when ``parameter_version_id`` is not the robot's active version:
    computed on every read, never stored. A recompensation rewrites ``compensated`` and
    ``parameter_version_id`` in place (audited with the version it replaced), reading the
    joint targets as ``joint_targets`` says: ``as-taught`` (kept) or ``nominal`` (compensated;
    docs/compensation.md), as chosen at the upload (a target set: as-taught), and with the
    joint-change limit chosen there (``max_joint_change_deg``)."""

    __tablename__ = "compensated_programs"
    __table_args__ = (
        CheckConstraint("kind IN ('targets', 'rapid', 'krl', 'urscript')", name="kind"),
        CheckConstraint("joint_targets IN ('as-taught', 'nominal')", name="joint_targets"),
        CheckConstraint(
            "max_joint_change_deg IS NULL OR "
            "(max_joint_change_deg > 0 AND max_joint_change_deg <= 360)",
            name="max_joint_change_deg",
        ),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(100))
    kind: Mapped[str] = mapped_column(String(16))
    # versions are deleted only with their robot, and its programs go with it
    parameter_version_id: Mapped[int] = mapped_column(
        ForeignKey("parameter_versions.id", ondelete="CASCADE"), index=True
    )
    joint_targets: Mapped[str] = mapped_column(
        String(16), default="as-taught", server_default="as-taught"
    )
    # the largest change of a joint a compensated target was allowed, deg (None: the
    # library's default; larger is an audited override a recompensation keeps)
    max_joint_change_deg: Mapped[float | None]
    source: Mapped[str] = mapped_column(Text)
    compensated: Mapped[str] = mapped_column(Text)
    # the outcome in two numbers, for lists: targets (or motion points) compensated, and the
    # largest predicted residual over the reachable ones (mm; None: none reachable)
    n_targets: Mapped[int]
    n_reachable: Mapped[int]
    max_residual_mm: Mapped[float | None]
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    created_by_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
