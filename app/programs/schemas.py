"""Compensation requests and answers, and stored compensated programs (mm, deg)."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import BaseModel, Field, model_validator

from app.schemas import BodyId, Finite, JointDeg, Strict
from multical.compensation.programs import MAX_JOINT_CHANGE_DEG, JointMode

MAX_TARGETS = 10_000
"""Targets per request: a whole offline program's points, and a bounded computation."""

ProgramFormat = Literal["rapid", "krl", "urscript"]
PROGRAM_FORMATS: tuple[ProgramFormat, ...] = ("rapid", "krl", "urscript")
FORMAT_EXTENSIONS: dict[ProgramFormat, str] = {
    "rapid": ".mod",
    "krl": ".dat",
    "urscript": ".script",
}
"""The extension a downloaded program's file gets when its name has none of its format's."""

JointTargets = JointMode
"""What a controller program's joint targets are (docs/compensation.md, "Joint targets"): joints
taught on the robot, kept byte for byte, or joints computed with the nominal model, compensated
(the library's ``joint_targets``). A target set is stored as-taught: it has no joint targets."""

POSITION_FIELDS = ("x_mm", "y_mm", "z_mm")
ORIENTATION_FIELDS = ("roll_deg", "pitch_deg", "yaw_deg")
CoordinateMm = Field(ge=-100_000, le=100_000, description="base frame, mm")
AngleDeg = Field(None, ge=-360, le=360, description="deg")


class TargetIn(Strict):
    """A TCP target in the robot base frame: the ball centre (mm) and, optionally, the TCP
    orientation ``Rz(yaw) Ry(pitch) Rx(roll)`` (deg; all three or none: without them the rod
    points down). ``seed_joints_deg``: the program's joints, whose IK branch is preferred."""

    name: str | None = Field(None, max_length=100)
    x_mm: Finite = CoordinateMm
    y_mm: Finite = CoordinateMm
    z_mm: Finite = CoordinateMm
    roll_deg: Finite | None = AngleDeg
    pitch_deg: Finite | None = AngleDeg
    yaw_deg: Finite | None = AngleDeg
    seed_joints_deg: list[JointDeg] | None = Field(None, min_length=1, max_length=12)

    @model_validator(mode="after")
    def _all_angles_or_none(self) -> TargetIn:
        given = [getattr(self, f) is not None for f in ORIENTATION_FIELDS]
        if any(given) and not all(given):
            missing = [f for f, g in zip(ORIENTATION_FIELDS, given, strict=True) if not g]
            raise ValueError(
                f"give roll_deg, pitch_deg and yaw_deg together (missing {', '.join(missing)}), "
                "or none of them for the rod pointing down"
            )
        return self

    def rpy_deg(self) -> tuple[float, float, float] | None:
        """(roll, pitch, yaw) in deg, or None for the rod pointing down."""
        if self.roll_deg is None or self.pitch_deg is None or self.yaw_deg is None:
            return None
        return self.roll_deg, self.pitch_deg, self.yaw_deg


class CompensateIn(Strict):
    """``POST /robots/{robot_id}/compensate`` as JSON."""

    targets: list[TargetIn] = Field(min_length=1, max_length=MAX_TARGETS)
    version_id: BodyId | None = Field(
        None, description="the parameter version to compensate with (default: the active one)"
    )
    store: bool = Field(False, description="keep it as a compensated program of the robot")
    name: str | None = Field(
        None, min_length=1, max_length=100, description="the stored program's name"
    )


class CompensatedTarget(BaseModel):
    """One target's answer: the motor joints for the calibrated model (deg), the corrected
    target to give a controller that keeps its nominal model (base frame, mm and deg), the
    predicted residual (mm) and whether a branch within the joint limits reaches it (when
    not, the numbers are null)."""

    name: str | None
    reachable: bool
    joints_deg: list[float] | None
    x_mm: float | None
    y_mm: float | None
    z_mm: float | None
    roll_deg: float | None
    pitch_deg: float | None
    yaw_deg: float | None
    residual_mm: float | None


class CompensationOut(BaseModel):
    robot_id: int
    parameter_version_id: int = Field(description="the version the joints were computed with")
    parameter_version: int = Field(description="that version's number")
    n_targets: int
    n_reachable: int
    max_residual_mm: float | None = Field(description="over the reachable targets")
    targets: list[CompensatedTarget]
    program_id: int | None = Field(description="the stored program (null unless store)")


JOINT_CHANGE_HELP = (
    f"the largest change of a joint a compensated target may make, deg (default "
    f"{MAX_JOINT_CHANGE_DEG:g}: a calibration's corrections are tenths of a degree, more "
    "happens near a singularity); a larger value is an explicit override, audited"
)


class ProgramOut(BaseModel):
    """A stored compensated program. ``stale``: made for a version other than the robot's
    active one (computed now); a PLC refuses to start it (docs/gateway.md)."""

    id: int
    robot_id: int
    name: str
    kind: str
    parameter_version_id: int
    parameter_version: int
    active_parameter_version_id: int | None
    active_parameter_version: int | None
    stale: bool
    state: str = Field(description="'current', or 'STALE: made for version N, active is M'")
    joint_targets: JointTargets = Field(
        description="how its joint targets were read: as-taught (kept) or nominal (compensated)"
    )
    max_joint_change_deg: float | None = Field(
        description="the largest change of a joint a compensated target was allowed (deg): "
        "the default, or an override given at the upload; null for a target set (no program "
        "branch to compare with)"
    )
    joint_change_override: bool = Field(
        description="the limit is above the default: an explicit, audited override"
    )
    n_targets: int
    n_reachable: int
    max_residual_mm: float | None = Field(description="predicted, over the reachable targets")
    created_at: dt.datetime
    created_by_id: int | None


class ProgramDetail(ProgramOut):
    source: str
    compensated: str


class ProgramIn(Strict):
    """``POST /robots/{robot_id}/programs`` as JSON (the dashboard's upload form)."""

    text: str = Field(min_length=1, description="the controller program, as in its file")
    name: str = Field(min_length=1, max_length=100, description="its file name, e.g. seam.mod")
    format: ProgramFormat | None = Field(
        None, description="rapid, krl or urscript (default: from the name's extension)"
    )
    version_id: BodyId | None = Field(
        None, description="the parameter version to compensate with (default: the active one)"
    )
    joint_targets: JointTargets = Field(
        "as-taught",
        description="as-taught: joint targets taught on the robot, left byte for byte; "
        "nominal: computed with the nominal model (offline programming), compensated",
    )
    max_joint_change_deg: float | None = Field(None, gt=0, le=360, description=JOINT_CHANGE_HELP)


class ProgramTarget(BaseModel):
    """One compensated target of a controller program (a Cartesian one, or a joint target read
    as nominal): its name and (1-based) line in the program, the predicted residual (mm) of the
    calibrated robot at the compensated joints, and how far the compensation moved a joint."""

    name: str
    line: int
    residual_mm: float
    reachable: bool
    joint_change_deg: float = Field(
        description="the largest change of a joint from the program's own joints (deg): a "
        "calibration's few tenths, more near a singularity"
    )


class ProgramUploadOut(ProgramOut):
    """The stored program and its targets as compensated."""

    targets: list[ProgramTarget]
