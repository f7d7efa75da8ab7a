"""Cells, robots, rods, fixtures and parameter versions on the wire (mm and degrees)."""

from __future__ import annotations

import datetime as dt
import unicodedata
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, Field, model_validator

from app.schemas import ORM, BodyId, Finite, Name, Strict

Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
# why plant policy changes (levels, schedules, fixtures, rods): recorded in the audit log
PolicyReason = Annotated[
    str,
    Field(
        min_length=3,
        max_length=1000,
        description="why (recorded in the audit log with the old and new values)",
    ),
]


def _printable(name: str) -> str:
    """Cell and robot names are shown in pages, file names and CSV files: no control
    characters (line breaks, tabs, escapes)."""
    for i, ch in enumerate(name):
        if unicodedata.category(ch) == "Cc" or ch in "\u2028\u2029":
            raise ValueError(
                f"a name cannot hold control characters such as line breaks or tabs "
                f"(U+{ord(ch):04X} at position {i}); use printable characters"
            )
    return name


ShownName = Annotated[Name, AfterValidator(_printable)]


# how a stored robot model was given (the robot_models table's CHECK constraint)
SourceKind = Literal["preset", "robot_file", "urdf"]


class CellCreate(Strict):
    name: ShownName
    description: str = Field("", max_length=1000)


class CellUpdate(Strict):
    name: ShownName | None = None
    description: str | None = Field(None, max_length=1000)
    stop_flag: bool | None = Field(None, description="the flag the PLC reads from status")


class CellOut(ORM):
    id: int
    name: str
    description: str
    stop_flag: bool
    alarm_level: Literal["ok", "warning", "alarm"]
    robot_state: Literal["unknown", "idle", "busy", "fault"]
    last_heartbeat_at: dt.datetime | None
    created_at: dt.datetime


class MdhRow(Strict):
    theta_deg: Finite
    d_mm: Finite
    a_mm: Finite
    alpha_deg: Finite
    beta_deg: Finite = 0.0


class RobotModelCreate(Strict):
    """A robot description to store: exactly one of ``preset``, ``robot_file`` and ``urdf``
    (validated as ``multical robot import`` does; errors name the field). Stored under
    ``name`` as its next version: nothing stored is replaced."""

    name: Name
    preset: Name | None = Field(None, description="a preset name or alias (ur5e, kr16, ...)")
    robot_file: dict[str, Any] | None = Field(
        None, description="a multical.robot/1 document (multical robot import -o robot.json)"
    )
    urdf: str | None = Field(None, max_length=2_000_000, description="a URDF's XML text")
    base_link: Name | None = Field(None, description="URDF: the base link (default: the root)")
    flange_link: Name | None = Field(
        None, description="URDF: the flange link (default: tool0, flange, or the one leaf)"
    )


class RobotModelOut(ORM):
    id: int
    name: str
    version: int
    source_kind: SourceKind
    description: dict[str, Any] = Field(description="the multical.robot/1 document")
    n_joints: int
    created_at: dt.datetime


class RobotCreate(Strict):
    cell_id: BodyId
    name: ShownName
    model: Name = "staubli_tx90"
    robot_model_id: BodyId | None = Field(
        None,
        description="a stored robot model (POST /robot-models): its rows, limits, speeds and "
        "collision radii; omit for a preset named by 'model' (stored on first use)",
    )
    nominal_mdh: list[MdhRow] | None = Field(
        None, min_length=1, max_length=12, description="flange model; omit for a known model"
    )
    joint_limits_deg: list[Annotated[list[Finite], Field(min_length=2, max_length=2)]] | None = (
        Field(None, max_length=12)
    )
    warning_level_mm: Finite = Field(0.3, gt=0)
    alarm_level_mm: Finite = Field(0.5, gt=0)

    @model_validator(mode="after")
    def _levels(self) -> RobotCreate:
        if self.alarm_level_mm < self.warning_level_mm:
            raise ValueError("alarm_level_mm must not be below warning_level_mm")
        return self


class RobotUpdate(Strict):
    """Admins: the robot's levels are plant policy (a verdict is judged against them). Every
    change is audited with the old and new values and ``reason``."""

    name: ShownName | None = None
    warning_level_mm: Finite | None = Field(None, gt=0)
    alarm_level_mm: Finite | None = Field(None, gt=0)
    reason: PolicyReason


class RobotOut(ORM):
    id: int
    cell_id: int
    name: str
    model: str
    robot_model_id: int | None = None
    nominal_mdh: list[MdhRow]
    joint_limits_deg: list[list[float]]
    warning_level_mm: float
    alarm_level_mm: float
    active_parameter_version_id: int | None = None
    created_at: dt.datetime


class RodCreate(Strict):
    """Admins: the new rod becomes the cell's current one; replacing one needs ``reason``."""

    cell_id: BodyId
    name: Name = "rod"
    l1_mm: Finite = Field(gt=0)
    l2_mm: Finite = Field(gt=0)
    gamma_deg: Finite = Field(ge=0, le=180)
    reason: PolicyReason | None = Field(None, description="required to replace a current rod")


class RodOut(ORM):
    id: int
    cell_id: int
    name: str
    l1_mm: float
    l2_mm: float
    gamma_deg: float
    is_current: bool
    created_at: dt.datetime


class FixtureCreate(Strict):
    """Admins: the new fixture becomes the cell's current one; replacing one needs
    ``reason``."""

    cell_id: BodyId
    name: Name = "fixture"
    positions_mm: list[Vec3] = Field(
        min_length=5, max_length=5, description="datum of each mounting position in W, mm"
    )
    home_position: int = Field(1, ge=1, le=5, description="where the device stays for checks")
    base_origin_mm: Vec3 | None = Field(
        None,
        description="installed pose of W in the robot base: its origin (the datum of position "
        "1), mm; the planner's device pose until a calibration identifies it",
    )
    base_yaw_deg: Finite | None = Field(None, description="W's turn about the base z axis, deg")
    reason: PolicyReason | None = Field(
        None, description="required to replace a current fixture (audited)"
    )


class FixtureOut(ORM):
    id: int
    cell_id: int
    name: str
    positions_mm: list[list[float]]
    home_position: int
    base_origin_mm: list[float] | None
    base_yaw_deg: float | None
    is_current: bool
    created_at: dt.datetime


class ParameterVersionCreate(Strict):
    result: dict[str, Any] = Field(description="a multical.result/1 document")
    session_id: BodyId | None = None
    note: str = Field("", max_length=1000)


class ParameterVersionOut(ORM):
    id: int
    robot_id: int
    version: int
    status: Literal["candidate", "active", "superseded", "rejected"]
    mdh: list[MdhRow]
    session_id: int | None
    solver_options: dict[str, Any]
    note: str
    created_at: dt.datetime
    created_by_id: int | None
    approved_by_id: int | None
    approved_at: dt.datetime | None
    activated_at: dt.datetime | None
    activated_by_id: int | None = Field(
        description="who activated it last (a rollback's operator, not the first approver)"
    )


class MdhDiffRow(Strict):
    joint: int
    theta_deg: float
    d_mm: float
    a_mm: float
    alpha_deg: float
    beta_deg: float


class ParameterDiff(Strict):
    base: str = Field(description="'nominal' or 'version <n>'")
    other: str
    rows: list[MdhDiffRow] = Field(description="other - base, per joint")
    max_abs_length_mm: float
    max_abs_angle_deg: float


class ActivateIn(Strict):
    """No body activates a version that passes the approval gate (app/robots/gate.py). One
    that fails needs an admin, ``override: true`` and a written ``reason`` (audited)."""

    override: bool = False
    reason: str | None = Field(None, max_length=1000)


class VerdictOut(ORM):
    """The candidate against the robot's lines (app/robots/gate.py): absolute, on the largest
    error at the validation targets, against the warning level. ``recorded``: the frozen
    record (the levels and numbers it was judged on); else a preview against the levels now
    (a version no validation measured, before its activation)."""

    passed: bool
    outcome: Literal["PASSED", "FAILED", "LEVELS NOT RECORDED"]
    basis: str
    summary: str
    warning_mm: float | None = Field(description="the warning level it was judged against")
    alarm_mm: float | None
    limit_mm: float | None
    after_rms_mm: float | None
    after_max_mm: float | None
    before_rms_mm: float | None
    before_max_mm: float | None
    errors_after_mm: list[float]
    errors_before_mm: list[float]
    reasons: list[str]
    recorded: bool
    levels_recorded: bool = Field(
        description="false for a validation stored before verdicts were: its levels are unknown"
    )
    verdict_id: int | None
    version_id: int | None
    recalibration_id: int | None
    job_id: int | None = Field(description="the validation check it judged")
    judged_at: dt.datetime | None = Field(description="when (None: not recorded)")
    overridden_by: str | None = Field(description="the admin who overrode a failure")
    overridden_at: dt.datetime | None
    override_reason: str | None
