"""Compensation with a robot's parameter version: what it is computed from (read in one
short session) and the computation itself, which holds no session, for target sets and
controller programs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from app.errors import ProblemError
from app.models import ParameterVersion
from app.programs.schemas import (
    PROGRAM_FORMATS,
    CompensatedTarget,
    CompensationOut,
    JointTargets,
    ProgramFormat,
    ProgramTarget,
    TargetIn,
)
from app.robots import repository as robots
from multical.compensation.programs import MAX_JOINT_CHANGE_DEG, compensate_program
from multical.compensation.targets import ROD_DOWN_RPY_RAD, compensate, target_frames
from multical.export.urdf import rpy_from_R
from multical.identify.result import load_result
from multical.measurement.errors import InputError


@dataclass(frozen=True)
class Basis:
    """What a compensation is computed from, read in one short session."""

    robot_id: int
    version_id: int
    version: int
    result: dict[str, Any]


def basis(db: Session, robot_id: int, version_id: int | None, field: str) -> Basis:
    """The robot's version ``version_id`` (``field`` names it in a refusal), else its
    active one; 409 when it has none active."""
    robots.get_robot(db, robot_id)
    if version_id is not None:
        version = robots.get_version(db, version_id, field)
        if version.robot_id != robot_id:
            raise ProblemError(
                422,
                f"parameter version {version_id} belongs to robot {version.robot_id}, not "
                f"robot {robot_id}; give one of this robot's versions or leave it out",
                field=field,
            )
    else:
        found = robots.active_version(db, robot_id)
        if found is None:
            raise ProblemError(
                409,
                f"robot {robot_id} has no active parameter version to compensate with: "
                "approve a calibration first, or give version_id",
                field="path.robot_id",
            )
        version = found
    return Basis(robot_id, version.id, version.version, version.result)


def basis_of(version: ParameterVersion) -> Basis:
    return Basis(version.robot_id, version.id, version.version, version.result)


def compute(b: Basis, targets: list[TargetIn], field: str = "body.targets") -> CompensationOut:
    """Per target the motor joints (deg), the corrected target (mm, deg), the predicted
    residual (mm) and whether it is reachable, with version ``b``. Pure numbers: holds no
    session (it runs outside the request's transaction)."""
    result = load_result(b.result)
    n_joints = result.robot.n_joints
    if n_joints != 6:
        raise ProblemError(
            409, f"compensation needs a 6-joint robot; this one has {n_joints}", field=field
        )
    n = len(targets)
    p_mm = np.array([[t.x_mm, t.y_mm, t.z_mm] for t in targets], dtype=float)
    rpy_rad = np.tile(ROD_DOWN_RPY_RAD, (n, 1))
    seed_rad = np.zeros((n, n_joints))
    for i, t in enumerate(targets):
        given = t.rpy_deg()
        if given is not None:
            rpy_rad[i] = np.deg2rad(given)
        if t.seed_joints_deg is not None:
            if len(t.seed_joints_deg) != n_joints:
                raise ProblemError(
                    422,
                    f"has {len(t.seed_joints_deg)} joints; the robot has {n_joints}",
                    field=f"{field}[{i}].seed_joints_deg",
                )
            seed_rad[i] = np.deg2rad(t.seed_joints_deg)
    try:
        out = compensate(result, target_frames(p_mm, rpy_rad), seed_rad)
    except InputError as exc:
        raise ProblemError(409, f"parameter version {b.version_id}: {exc}", field=field) from None
    answers = []
    for t, q, T, res, ok in zip(
        targets, out.q_rad, out.corrected_T_base_tcp, out.residual_mm, out.reachable, strict=True
    ):
        if not ok:
            answers.append(CompensatedTarget(
                name=t.name, reachable=False, joints_deg=None, x_mm=None, y_mm=None, z_mm=None,
                roll_deg=None, pitch_deg=None, yaw_deg=None, residual_mm=None,
            ))  # fmt: skip
            continue
        rpy_deg = np.rad2deg(rpy_from_R(T[:3, :3]))
        answers.append(CompensatedTarget(
            name=t.name, reachable=True, joints_deg=[float(v) for v in np.rad2deg(q)],
            x_mm=float(T[0, 3]), y_mm=float(T[1, 3]), z_mm=float(T[2, 3]),
            roll_deg=float(rpy_deg[0]), pitch_deg=float(rpy_deg[1]), yaw_deg=float(rpy_deg[2]),
            residual_mm=float(res),
        ))  # fmt: skip
    reachable = [a.residual_mm for a in answers if a.residual_mm is not None]
    return CompensationOut(
        robot_id=b.robot_id,
        parameter_version_id=b.version_id,
        parameter_version=b.version,
        n_targets=n,
        n_reachable=len(reachable),
        max_residual_mm=max(reachable) if reachable else None,
        targets=answers,
        program_id=None,
    )


@dataclass(frozen=True)
class ProgramComputation:
    """A controller program compensated with version ``basis``: the text and its targets."""

    basis: Basis
    text: str
    targets: list[ProgramTarget]
    max_residual_mm: float
    joint_targets: JointTargets = "as-taught"
    max_joint_change_deg: float | None = None  # None: the library's default


def compute_program(
    b: Basis,
    text: str,
    fmt: ProgramFormat,
    field: str,
    refusal: int = 422,
    joint_targets: JointTargets = "as-taught",
    max_joint_change_deg: float | None = None,
) -> ProgramComputation:
    """``text`` with every Cartesian target compensated with version ``b`` for the
    controller's nominal model (docs/compensation.md), its joint targets kept (``as-taught``)
    or compensated as the nominal model's (``nominal``), every other byte as it was. A program
    the parser or the robot refuses is answered ``refusal`` with the library's sentence
    (``line L, column C: ...``) under ``field``; so is a target turning a joint more than
    ``max_joint_change_deg`` (None: the library's default). Pure numbers: holds no session."""
    result = load_result(b.result)
    if result.robot.n_joints != 6:
        raise ProblemError(
            409,
            f"compensation needs a 6-joint robot; this one has {result.robot.n_joints}",
            field=field,
        )
    try:
        out = compensate_program(
            text, fmt, result, result.nominal, joint_targets=joint_targets,
            max_joint_change_deg=(
                MAX_JOINT_CHANGE_DEG if max_joint_change_deg is None else max_joint_change_deg
            ),
        )  # fmt: skip
    except InputError as exc:
        raise ProblemError(refusal, f"{fmt} program: {exc}", field=field) from None
    targets = [
        ProgramTarget(
            name=t.name,
            line=t.line,
            residual_mm=t.residual_mm,
            reachable=t.reachable,
            joint_change_deg=t.joint_change_deg,
        )
        for t in out.targets
    ]
    return ProgramComputation(
        b, out.text, targets, out.max_residual_mm, joint_targets, max_joint_change_deg
    )


@dataclass(frozen=True)
class Recompensation:
    """What recompensating a program needs, read in one short session: the version it was
    made for, the active one to compute with, and its targets (a controller program: its
    source, and how its joint targets were read when stored)."""

    program_id: int
    made_for_id: int
    basis: Basis
    targets: list[TargetIn]
    kind: str = "targets"
    source: str = ""
    joint_targets: JointTargets = "as-taught"
    max_joint_change_deg: float | None = None


def recompute(plan: Recompensation) -> CompensationOut | ProgramComputation:
    """A planned recompensation's computation (no session): the stored targets, or the
    stored program source with its stored joint-target mode and joint-change limit (a target
    the new version cannot reach, or turns a joint past the limit: 409 naming its line)."""
    if plan.kind in PROGRAM_FORMATS:
        fmt: ProgramFormat = plan.kind
        return compute_program(
            plan.basis, plan.source, fmt, "path.program_id", 409, plan.joint_targets,
            plan.max_joint_change_deg,
        )  # fmt: skip
    return compute(plan.basis, plan.targets, "source.targets")
