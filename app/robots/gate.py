"""The approval gate: may this parameter version become the robot's active one?

The verdict is absolute, against the robot's **warning** level (``Robot.warning_level_mm``),
never relative to the version it replaces: a candidate as bad as its predecessor fails too.
The warning line, not the alarm line, because checks start from the baseline taken with the
new version: a version that is already past the warning line at its own validation leaves no
room before the first warning and carries the error it was meant to remove.

What is compared: the **largest** absolute TCP error at the validation targets (the
recalibration's validation check, with the device at home; ``validation.after_max_mm``). A
version that no recalibration validated (an uploaded result, a rollback to one) is judged
by what it carries, its identification residuals (``result.residuals.max_mm``), and says so
(``basis``). A version whose validation has not run yet has no verdict and fails.

Failing versions are activated only by an admin with an explicit override and a written
reason; :func:`require` enforces it for every route that activates (robots.service.activate).
Never commits.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.errors import ProblemError
from app.models import ParameterVersion, Recalibration, Robot, User


@dataclass(frozen=True)
class Verdict:
    """A version judged against its robot's lines (mm)."""

    passed: bool
    basis: str  # "validation" | "identification residuals" | "not validated yet"
    warning_mm: float
    alarm_mm: float
    limit_mm: float  # the line the gate uses: the warning level
    after_rms_mm: float | None = None
    after_max_mm: float | None = None
    before_rms_mm: float | None = None
    before_max_mm: float | None = None
    errors_after_mm: list[float] = field(default_factory=list)
    errors_before_mm: list[float] = field(default_factory=list)
    reasons: list[str] = field(default_factory=list)

    @property
    def summary(self) -> str:
        """The numbers in one line, for confirmations, errors and the audit log."""

        def mm(v: float | None) -> str:
            return "n/a" if v is None else f"{v:.3f} mm"

        verdict = "PASSED" if self.passed else "FAILED"
        before = (
            f"; before: RMS {mm(self.before_rms_mm)}, max {mm(self.before_max_mm)}"
            if self.before_max_mm is not None
            else ""
        )
        return (
            f"{verdict} ({self.basis}): after: RMS {mm(self.after_rms_mm)}, max "
            f"{mm(self.after_max_mm)}{before}; warning {mm(self.warning_mm)}, alarm "
            f"{mm(self.alarm_mm)}"
        )

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "summary": self.summary}


def _failed(robot: Robot, basis: str, reason: str) -> Verdict:
    w, a = robot.warning_level_mm, robot.alarm_level_mm
    return Verdict(False, basis, w, a, w, reasons=[reason])


def _judged(robot: Robot, basis: str, what: str, **numbers: Any) -> Verdict:
    """Pass when ``numbers['after_max_mm']`` (``what``) is below the warning level."""
    w, a = robot.warning_level_mm, robot.alarm_level_mm
    after_max = float(numbers["after_max_mm"])
    reasons = (
        []
        if after_max < w
        else [f"{what} {after_max:.3f} mm is not below the warning level {w:.3f} mm"]
    )
    return Verdict(not reasons, basis, w, a, w, reasons=reasons, **numbers)


def judge_validation(robot: Robot, validation: dict[str, Any]) -> Verdict:
    """A recalibration's validation (after_* and before_* in mm) against the robot's lines."""
    if validation.get("after_max_mm") is None:
        return _failed(robot, "not validated yet", "the validation check has not run yet")
    return _judged(
        robot,
        "validation",
        "max error after",
        after_rms_mm=validation.get("after_rms_mm"),
        after_max_mm=float(validation["after_max_mm"]),
        before_rms_mm=validation.get("before_rms_mm"),
        before_max_mm=validation.get("before_max_mm"),
        errors_after_mm=list(validation.get("errors_after_mm") or []),
        errors_before_mm=list(validation.get("errors_before_mm") or []),
    )


def judge_residuals(robot: Robot, version: ParameterVersion) -> Verdict:
    """A version no recalibration validated: its identification residuals."""
    res = (version.result or {}).get("residuals") or {}
    basis = "identification residuals"
    if res.get("max_mm") is None:
        return _failed(robot, basis, "the result has no residual statistics (residuals.max_mm)")
    return _judged(
        robot,
        basis,
        "max identification residual",
        after_rms_mm=res.get("rms_mm"),
        after_max_mm=float(res["max_mm"]),
    )


def verdict(db: Session, version: ParameterVersion) -> Verdict:
    robot = db.get(Robot, version.robot_id)
    assert robot is not None  # versions cascade with their robot
    recal = db.scalar(
        select(Recalibration)
        .where(Recalibration.candidate_version_id == version.id)
        .order_by(Recalibration.id.desc())
        .limit(1)
    )
    if recal is not None:
        return judge_validation(robot, recal.validation or {})
    return judge_residuals(robot, version)


@dataclass(frozen=True)
class Override:
    """An admin's explicit decision to activate a version that failed the gate."""

    reason: str


def require(verdict: Verdict, actor: User, override: Override | None, field: str) -> None:
    """Refuse a failed verdict unless an admin overrides it with a written reason."""
    if verdict.passed:
        return
    if override is None:
        raise ProblemError(
            409,
            f"the candidate failed the approval gate: {'; '.join(verdict.reasons)} "
            f"({verdict.summary}). Measure again (a new recalibration), or an admin may "
            "override with a written reason",
            field=field,
        )
    if actor.role != "admin":
        raise ProblemError(
            403,
            f"only an admin may override a failed validation; {actor.username} is {actor.role}",
            field=f"{field}.override",
        )
    if len(override.reason.strip()) < 10:
        raise ProblemError(
            422,
            "an override needs a written reason (at least 10 characters): why activate "
            "parameters that failed their validation",
            field=f"{field}.reason",
        )
