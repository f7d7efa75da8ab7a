"""Cells and what they hold: robot, rods, fixtures, and the robot's parameter versions."""

from __future__ import annotations

import datetime as dt
from enum import StrEnum
from typing import Any

from sqlalchemy import (
    CheckConstraint,
    ForeignKey,
    Index,
    String,
    Text,
    UniqueConstraint,
    false,
    text,
)
from sqlalchemy.orm import Mapped, mapped_column

from app.models.base import Base, str_enum, utcnow
from app.models.monitoring import Level


class RobotState(StrEnum):
    """The robot's state as its gateway's last heartbeat said (``unknown`` before one)."""

    UNKNOWN = "unknown"
    IDLE = "idle"
    BUSY = "busy"
    FAULT = "fault"


ALARM_LEVELS = tuple(Level)
ROBOT_STATES = tuple(RobotState)


class Cell(Base):
    """A robot cell: the unit a gateway token is scoped to. Holds the PLC-facing state."""

    __tablename__ = "cells"
    __table_args__ = (
        CheckConstraint("alarm_level IN ('ok', 'warning', 'alarm')", name="alarm_level"),
        CheckConstraint("robot_state IN ('unknown', 'idle', 'busy', 'fault')", name="robot_state"),
        CheckConstraint(
            "plc_link IS NULL OR plc_link IN ('connected', 'unreachable')", name="plc_link"
        ),
        # an id is never given again (SQLite would reuse the largest after a deletion): what
        # still names a deleted cell by id never names another (migration 0007)
        {"sqlite_autoincrement": True},
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100), unique=True)
    description: Mapped[str] = mapped_column(String(1000), default="")
    stop_flag: Mapped[bool] = mapped_column(default=False)
    alarm_level: Mapped[Level] = mapped_column(str_enum(Level, 16), default=Level.OK)
    robot_state: Mapped[RobotState] = mapped_column(
        str_enum(RobotState, 16), default=RobotState.UNKNOWN
    )
    last_heartbeat_at: Mapped[dt.datetime | None]  # wall clock: the gateway's freshness
    # what the last heartbeat told: the stop flag its answer carried (the PLC has it), its
    # plant-clock time (app.clock: the fleet page's staleness), the bridge's PLC link
    stop_flag_heard: Mapped[bool] = mapped_column(default=False, server_default=false())
    last_heard_at: Mapped[dt.datetime | None]
    plc_link: Mapped[str | None] = mapped_column(String(16))
    plc_link_since: Mapped[dt.datetime | None]
    # alarm notifications are POSTed here (JSON) besides MULTICAL_WEBHOOK_URLS
    webhook_url: Mapped[str | None] = mapped_column(String(500))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


ROBOT_MODEL_SOURCES = ("preset", "robot_file", "urdf")


class RobotModel(Base):
    """A stored robot description: a validated ``multical.robot/1`` document (MDH rows,
    joint limits, speeds, reach, capsule radii, fixed frames), versioned by name. Rows are
    immutable: an upload under a name already stored is its next version; a model robots
    refer to cannot be deleted. ``source_text`` keeps an uploaded URDF as it came."""

    __tablename__ = "robot_models"
    __table_args__ = (
        UniqueConstraint("name", "version"),
        CheckConstraint("source_kind IN ('preset', 'robot_file', 'urdf')", name="source_kind"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100))
    version: Mapped[int]
    description: Mapped[dict[str, Any]]
    source_kind: Mapped[str] = mapped_column(String(16))
    source_text: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class Robot(Base):
    """The cell's robot: model, nominal flange MDH rows (mm/deg) and joint limits (deg);
    ``robot_model_id`` the stored description its kinematics come from (None: the rows and
    limits alone, as before robot models were stored)."""

    __tablename__ = "robots"

    id: Mapped[int] = mapped_column(primary_key=True)
    cell_id: Mapped[int] = mapped_column(ForeignKey("cells.id", ondelete="CASCADE"), unique=True)
    name: Mapped[str] = mapped_column(String(100))
    model: Mapped[str] = mapped_column(String(100))
    robot_model_id: Mapped[int | None] = mapped_column(
        ForeignKey("robot_models.id", ondelete="RESTRICT"), index=True
    )
    nominal_mdh: Mapped[list[Any]]
    joint_limits_deg: Mapped[list[Any]]
    warning_level_mm: Mapped[float] = mapped_column(default=0.3)
    alarm_level_mm: Mapped[float] = mapped_column(default=0.5)
    # a level is left downwards only below level - hysteresis (multical.monitoring.alarm)
    hysteresis_mm: Mapped[float] = mapped_column(default=0.05)
    # an alarm-level robot alarm sets the cell's stop flag
    stop_on_alarm: Mapped[bool] = mapped_column(default=True)
    # orientations per check (k) and configurations per recalibration
    check_targets_k: Mapped[int] = mapped_column(default=6)
    recalibration_n: Mapped[int] = mapped_column(default=30)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class Rod(Base):
    """A measuring rod (Eq. 1): l1, l2 in mm, gamma in degrees. One is current per cell."""

    __tablename__ = "rods"
    __table_args__ = (
        Index(
            "uq_rods_current_cell_id",
            "cell_id",
            unique=True,
            sqlite_where=text("is_current"),
            postgresql_where=text("is_current"),
        ),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    cell_id: Mapped[int] = mapped_column(ForeignKey("cells.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(100))
    l1_mm: Mapped[float]
    l2_mm: Mapped[float]
    gamma_deg: Mapped[float]
    is_current: Mapped[bool] = mapped_column(default=True)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class Fixture(Base):
    """The fixture's five measured mounting positions (device frame W, mm) and the device's
    home position for checks (1-based index into them). One is current per cell."""

    __tablename__ = "fixtures"
    __table_args__ = (
        Index(
            "uq_fixtures_current_cell_id",
            "cell_id",
            unique=True,
            sqlite_where=text("is_current"),
            postgresql_where=text("is_current"),
        ),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    cell_id: Mapped[int] = mapped_column(ForeignKey("cells.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(100))
    positions_mm: Mapped[list[Any]]
    home_position: Mapped[int] = mapped_column(default=1)
    # the installed pose of W in the robot base, as `multical plan --fixture X,Y,Z,YAW`:
    # the planner's T_base_W before the first calibration identifies it
    base_origin_mm: Mapped[list[Any] | None]
    base_yaw_deg: Mapped[float | None]
    is_current: Mapped[bool] = mapped_column(default=True)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class ParameterVersion(Base):
    """A calibration result (multical.result/1) with its provenance. At most one is active per
    robot (partial unique index); activation is audited."""

    __tablename__ = "parameter_versions"
    __table_args__ = (
        UniqueConstraint("robot_id", "version"),
        CheckConstraint(
            "status IN ('candidate', 'active', 'superseded', 'rejected')", name="status"
        ),
        Index(
            "uq_parameter_versions_active_robot_id",
            "robot_id",
            unique=True,
            sqlite_where=text("status = 'active'"),
            postgresql_where=text("status = 'active'"),
        ),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id", ondelete="CASCADE"), index=True)
    version: Mapped[int]
    status: Mapped[str] = mapped_column(String(16), default="candidate")
    mdh: Mapped[list[Any]]
    result: Mapped[dict[str, Any]]
    session_id: Mapped[int | None] = mapped_column(
        ForeignKey("measurement_sessions.id", ondelete="SET NULL")
    )
    solver_options: Mapped[dict[str, Any]] = mapped_column(default=dict)
    note: Mapped[str] = mapped_column(String(1000), default="")
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    created_by_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    approved_by_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    approved_at: Mapped[dt.datetime | None]
    activated_at: Mapped[dt.datetime | None]
    # who made it active the last time (a rollback's operator, not the first approver)
    activated_by_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))


VERDICT_BASES = ("validation", "identification residuals")


class RecordedVerdict(Base):
    """A parameter version judged by the approval gate (app/robots/gate.py), frozen: the
    levels it was judged against (mm), the numbers it was judged on, when, and an admin's
    override of a failure. Written once, by a validation (a recalibration's or a rollback's)
    or, for a version judged by its identification residuals, at its activation; the gate,
    the job page, the API and the export read it, never the robot's current levels.
    ``passed`` and the levels are NULL for a validation recorded before verdicts were
    (``levels not recorded``: it is approved only after a new validation)."""

    __tablename__ = "verdicts"
    __table_args__ = (
        CheckConstraint("basis IN ('validation', 'identification residuals')", name="basis"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id", ondelete="CASCADE"), index=True)
    version_id: Mapped[int] = mapped_column(
        ForeignKey("parameter_versions.id", ondelete="CASCADE"), index=True
    )
    recalibration_id: Mapped[int | None] = mapped_column(
        ForeignKey("recalibrations.id", ondelete="CASCADE"), index=True
    )
    job_id: Mapped[int | None]  # the validation check (no FK: jobs refer to recalibrations)
    basis: Mapped[str] = mapped_column(String(32))
    passed: Mapped[bool | None]
    warning_mm: Mapped[float | None]
    alarm_mm: Mapped[float | None]
    after_rms_mm: Mapped[float | None]
    after_max_mm: Mapped[float | None]
    before_rms_mm: Mapped[float | None]
    before_max_mm: Mapped[float | None]
    # errors_after_mm, errors_before_mm (per target), targets_deg, reasons
    detail: Mapped[dict[str, Any]] = mapped_column(default=dict)
    judged_at: Mapped[dt.datetime | None] = mapped_column(default=utcnow)
    overridden_by_id: Mapped[int | None] = mapped_column(
        ForeignKey("users.id", ondelete="SET NULL")
    )
    overridden_at: Mapped[dt.datetime | None]
    override_reason: Mapped[str | None] = mapped_column(String(1000))
