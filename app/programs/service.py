"""The robot's compensated programs: storing a computed compensation, recompensating a
stale one, reading them.

A program is any compensated artefact: a target set (``kind`` targets) or a controller
program (rapid, krl, urscript). It records the version it was made for; it is *stale* once
another version is active, which is computed from the robot's active version whenever it is
read (an activation needs to touch no program). Never commits. The request bodies are read
by ``parsing``, the numbers computed by ``compute`` (outside any transaction).
"""

from __future__ import annotations

import json
from typing import Any, cast

from sqlalchemy.orm import Session

from app import audit
from app.errors import ProblemError
from app.models import CompensatedProgram, User
from app.programs import repository
from app.programs.compute import (
    ProgramComputation,
    Recompensation,
    basis_of,
)
from app.programs.schemas import (
    FORMAT_EXTENSIONS,
    PROGRAM_FORMATS,
    CompensationOut,
    JointTargets,
    ProgramDetail,
    ProgramFormat,
    ProgramOut,
    TargetIn,
)
from app.robots import repository as robots
from multical.compensation.programs import EXTENSIONS, MAX_JOINT_CHANGE_DEG

# -- storing ---------------------------------------------------------------------------------


def _source(targets: list[TargetIn]) -> str:
    return json.dumps({"targets": [t.model_dump(exclude_none=True) for t in targets]})


def _compensated(out: CompensationOut) -> str:
    return json.dumps([t.model_dump() for t in out.targets])


def store(
    db: Session, out: CompensationOut, targets: list[TargetIn], name: str | None, actor: User
) -> CompensatedProgram:
    """Keep a computed target set as the robot's compensated program; audited."""
    program = repository.add(db, CompensatedProgram(
        robot_id=out.robot_id, name=name or f"{len(targets)} targets", kind="targets",
        parameter_version_id=out.parameter_version_id, source=_source(targets),
        compensated=_compensated(out), n_targets=out.n_targets, n_reachable=out.n_reachable,
        max_residual_mm=out.max_residual_mm, created_by_id=actor.id,
    ))  # fmt: skip
    audit.record(
        db, actor, "compensated_program.create", "compensated_program", program.id,
        robot_id=program.robot_id, kind=program.kind, parameter_version_id=out.parameter_version_id,
        n_targets=out.n_targets, n_reachable=out.n_reachable,
    )  # fmt: skip
    return program


def store_program(
    db: Session,
    comp: ProgramComputation,
    source: str,
    fmt: ProgramFormat,
    name: str,
    actor: User,
) -> CompensatedProgram:
    """Keep a compensated controller program (its source, compensated text and joint-target
    mode); audited."""
    b, n = comp.basis, len(comp.targets)
    program = repository.add(db, CompensatedProgram(
        robot_id=b.robot_id, name=name, kind=fmt, parameter_version_id=b.version_id,
        joint_targets=comp.joint_targets, max_joint_change_deg=comp.max_joint_change_deg,
        source=source, compensated=comp.text, n_targets=n, n_reachable=n,
        max_residual_mm=comp.max_residual_mm, created_by_id=actor.id,
    ))  # fmt: skip
    audit.record(
        db, actor, "compensated_program.create", "compensated_program", program.id,
        robot_id=program.robot_id, kind=fmt, parameter_version_id=b.version_id,
        joint_targets=comp.joint_targets, max_joint_change_deg=joint_change_limit(program),
        n_targets=n, n_reachable=n,
    )  # fmt: skip
    if joint_change_override(program):
        _audit_override(db, actor, program, comp)
    return program


def _audit_override(
    db: Session, actor: User, program: CompensatedProgram, comp: ProgramComputation
) -> None:
    """The joint-change override: who allowed which limit, and the targets that needed it."""
    audit.record(
        db, actor, "compensated_program.joint_change_override", "compensated_program",
        program.id, robot_id=program.robot_id, name=program.name,
        parameter_version_id=comp.basis.version_id,
        max_joint_change_deg=joint_change_limit(program), default_deg=MAX_JOINT_CHANGE_DEG,
        largest_joint_change_deg=max((t.joint_change_deg for t in comp.targets), default=0.0),
        targets_past_default=[t.name for t in comp.targets
                              if t.joint_change_deg > MAX_JOINT_CHANGE_DEG],
    )  # fmt: skip


def joint_change_limit(program: CompensatedProgram) -> float:
    """The joint-change limit the program is computed with, deg (its own, or the default)."""
    limit = program.max_joint_change_deg
    return MAX_JOINT_CHANGE_DEG if limit is None else float(limit)


def joint_change_override(program: CompensatedProgram) -> bool:
    return joint_change_limit(program) > MAX_JOINT_CHANGE_DEG


def plan_recompensation(
    db: Session, program: CompensatedProgram, limit: float | None = None
) -> Recompensation | None:
    """The recompensation of a stale program (a controller program's joint targets read as
    when it was stored, with its joint-change limit unless ``limit`` gives another); None
    for one made for the active version (nothing to do); 409 when the robot has no active
    version."""
    active = robots.active_version(db, program.robot_id)
    if active is None:
        raise ProblemError(
            409,
            f"robot {program.robot_id} has no active parameter version to recompensate with",
            field="path.program_id",
        )
    if program.parameter_version_id == active.id:
        return None
    if program.kind in PROGRAM_FORMATS:
        return Recompensation(
            program.id, program.parameter_version_id, basis_of(active), [], program.kind,
            program.source, _joint_targets(program),
            program.max_joint_change_deg if limit is None else limit,
        )  # fmt: skip
    targets = [TargetIn.model_validate(t) for t in json.loads(program.source)["targets"]]
    return Recompensation(program.id, program.parameter_version_id, basis_of(active), targets)


def _joint_targets(program: CompensatedProgram) -> JointTargets:
    # one of the two: the column's CHECK constraint holds it to them
    return cast("JointTargets", program.joint_targets)


def _stored(out: CompensationOut | ProgramComputation) -> tuple[str, int, int, float | None]:
    """(compensated, n_targets, n_reachable, max_residual_mm) as a program row keeps them."""
    if isinstance(out, ProgramComputation):
        n = len(out.targets)
        return out.text, n, n, out.max_residual_mm
    return _compensated(out), out.n_targets, out.n_reachable, out.max_residual_mm


def apply_recompensation(
    db: Session, plan: Recompensation, out: CompensationOut | ProgramComputation, actor: User
) -> CompensatedProgram:
    """Store a recompensation computed outside the session, in place; audited with the
    version it replaced (and a joint-change limit raised past the default: an override, also
    audited). Refused (409) when the active version changed meanwhile; a program another
    request recompensated meanwhile is left as that one made it."""
    program = repository.get(db, plan.program_id)
    active = robots.active_version(db, program.robot_id)
    if active is None or active.id != plan.basis.version_id:
        raise ProblemError(
            409,
            "another parameter version was activated while the program was computed; "
            "recompensate it again",
            field="path.program_id",
        )
    if program.parameter_version_id != plan.made_for_id:
        return program
    compensated, n_targets, n_reachable, max_residual_mm = _stored(out)
    program.parameter_version_id, program.compensated = active.id, compensated
    program.n_targets, program.n_reachable = n_targets, n_reachable
    program.max_residual_mm = max_residual_mm
    before = joint_change_limit(program)
    if program.kind in PROGRAM_FORMATS:
        program.max_joint_change_deg = plan.max_joint_change_deg
    db.flush()
    audit.record(
        db, actor, "compensated_program.recompensate", "compensated_program", program.id,
        robot_id=program.robot_id, previous_version_id=plan.made_for_id,
        parameter_version_id=active.id, joint_targets=program.joint_targets,
        max_joint_change_deg=joint_change_limit(program),
        n_targets=n_targets, n_reachable=n_reachable, max_residual_mm=max_residual_mm,
    )  # fmt: skip
    raised = joint_change_limit(program) != before and joint_change_override(program)
    if isinstance(out, ProgramComputation) and raised:  # a new override: audited as one
        _audit_override(db, actor, program, out)
    return program


# -- reading ---------------------------------------------------------------------------------


def file_name(program: CompensatedProgram) -> str:
    """A controller program's file name: its name, with its format's extension when the
    name has none of them (a KRL data list keeps the name its DEFDAT needs)."""
    if program.kind not in PROGRAM_FORMATS:
        return f"{program.name}.json"
    dot = program.name.rfind(".")
    if dot >= 0 and EXTENSIONS.get(program.name[dot:].lower()) == program.kind:
        return program.name
    return program.name + FORMAT_EXTENSIONS[program.kind]


def _state(stale: bool, made_for: int, active: int | None) -> str:
    if not stale:
        return "current"
    now = f"active is version {active}" if active is not None else "no version is active"
    return f"STALE: made for version {made_for}, {now}"


def describe(row: Any, detail: bool = False) -> ProgramOut:
    """A ``repository.listing`` row as the API answers it, ``stale`` computed now."""
    program, made_for, active_id, active = row
    stale = active_id != program.parameter_version_id
    values = {
        "id": program.id, "robot_id": program.robot_id, "name": program.name,
        "kind": program.kind, "joint_targets": program.joint_targets,
        "max_joint_change_deg": None if program.kind == "targets" else joint_change_limit(program),
        "joint_change_override": joint_change_override(program),
        "parameter_version_id": program.parameter_version_id,
        "parameter_version": made_for, "active_parameter_version_id": active_id,
        "active_parameter_version": active,
        "stale": stale, "state": _state(stale, made_for, active),
        "n_targets": program.n_targets, "n_reachable": program.n_reachable,
        "max_residual_mm": program.max_residual_mm,
        "created_at": program.created_at, "created_by_id": program.created_by_id,
    }  # fmt: skip
    if detail:
        return ProgramDetail(**values, source=program.source, compensated=program.compensated)
    return ProgramOut(**values)


def programs_of(
    db: Session, robot_id: int, limit: int, offset: int = 0
) -> tuple[int, list[ProgramOut]]:
    """One page of the robot's programs (404 for no such robot) and their count."""
    robots.get_robot(db, robot_id)
    total, rows = repository.page(db, robot_id, limit, offset)
    return total, [describe(r) for r in rows]


def program(db: Session, program_id: int) -> ProgramDetail:
    out = describe(repository.one_with_versions(db, program_id), detail=True)
    assert isinstance(out, ProgramDetail)
    return out
