"""Every query of the programs domain. Never commits."""

from __future__ import annotations

from typing import Any, cast

from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session, aliased

from app.errors import not_found
from app.models import CompensatedProgram, ParameterVersion

_MADE_FOR = aliased(ParameterVersion, name="made_for")
_ACTIVE = aliased(ParameterVersion, name="active")


def listing(robot_id: int) -> Select[Any]:
    """A robot's programs, newest first, each with the version it was made for and the
    robot's active one (None when none is active): what ``stale`` is computed from."""
    stmt = (
        select(CompensatedProgram, _MADE_FOR.version, _ACTIVE.id, _ACTIVE.version)
        .join(_MADE_FOR, _MADE_FOR.id == CompensatedProgram.parameter_version_id)
        .outerjoin(
            _ACTIVE,
            (_ACTIVE.robot_id == CompensatedProgram.robot_id) & (_ACTIVE.status == "active"),
        )
        .where(CompensatedProgram.robot_id == robot_id)
        .order_by(CompensatedProgram.id.desc())
    )
    return cast("Select[Any]", stmt)  # rows of four columns (the typing differs by version)


def one_with_versions(db: Session, program_id: int) -> Any:
    """The program with its versions (as a row of ``listing``), or 404."""
    robot_id = db.scalar(
        select(CompensatedProgram.robot_id).where(CompensatedProgram.id == program_id)
    )
    if robot_id is None:
        raise not_found(f"compensated program {program_id}", "path.program_id")
    return db.execute(listing(robot_id).where(CompensatedProgram.id == program_id)).one()


def get(db: Session, program_id: int) -> CompensatedProgram:
    program = db.get(CompensatedProgram, program_id)
    if program is None:
        raise not_found(f"compensated program {program_id}", "path.program_id")
    return program


def add(db: Session, program: CompensatedProgram) -> CompensatedProgram:
    db.add(program)
    db.flush()
    return program


def page(db: Session, robot_id: int, limit: int, offset: int) -> tuple[int, list[Any]]:
    """One page of ``listing`` and the count of all the robot's programs."""
    total = db.scalar(select(func.count()).where(CompensatedProgram.robot_id == robot_id)) or 0
    return total, list(db.execute(listing(robot_id).limit(limit).offset(offset)).all())


def of_robot(db: Session, robot_id: int, program_id: int) -> tuple[CompensatedProgram, int] | None:
    """The robot's program ``program_id`` with the number of the version it was made for
    (None: no such program, or another robot's)."""
    row = db.execute(
        select(CompensatedProgram, ParameterVersion.version)
        .join(ParameterVersion, ParameterVersion.id == CompensatedProgram.parameter_version_id)
        .where(CompensatedProgram.id == program_id, CompensatedProgram.robot_id == robot_id)
    ).one_or_none()
    return None if row is None else (row[0], int(row[1]))


def choices(db: Session, robot_id: int, limit: int = 200) -> list[tuple[int, str, str, int]]:
    """The robot's newest programs as (id, name, kind, the made-for version's number)."""
    rows = db.execute(
        select(
            CompensatedProgram.id,
            CompensatedProgram.name,
            CompensatedProgram.kind,
            ParameterVersion.version,
        )
        .join(ParameterVersion, ParameterVersion.id == CompensatedProgram.parameter_version_id)
        .where(CompensatedProgram.robot_id == robot_id)
        .order_by(CompensatedProgram.id.desc())
        .limit(limit)
    ).all()
    return [(int(i), str(n), str(k), int(v)) for i, n, k, v in rows]


def stamp(db: Session, program_id: int) -> tuple[int, int] | None:
    """Changes when the program is recompensated (its version) or deleted (None)."""
    row = db.execute(
        select(CompensatedProgram.parameter_version_id, CompensatedProgram.n_targets).where(
            CompensatedProgram.id == program_id
        )
    ).one_or_none()
    return None if row is None else (int(row[0]), int(row[1]))
