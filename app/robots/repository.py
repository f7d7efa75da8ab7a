"""Reads and writes of cells, robots, robot models, rods, fixtures, parameter versions and
their recorded verdicts. Never commits."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from sqlalchemy import Select, func, select, update
from sqlalchemy.orm import Session

from app.errors import not_found
from app.models import (
    Cell,
    Fixture,
    MeasurementSession,
    ParameterVersion,
    Recalibration,
    RecordedVerdict,
    Robot,
    RobotModel,
    Rod,
    User,
)


def get_cell(db: Session, cell_id: int, field: str = "path.cell_id") -> Cell:
    cell = db.get(Cell, cell_id)
    if cell is None:
        raise not_found(f"cell {cell_id}", field)
    return cell


def get_robot(db: Session, robot_id: int, field: str = "path.robot_id") -> Robot:
    robot = db.get(Robot, robot_id)
    if robot is None:
        raise not_found(f"robot {robot_id}", field)
    return robot


def get_robot_model(db: Session, model_id: int, field: str = "path.model_id") -> RobotModel:
    row = db.get(RobotModel, model_id)
    if row is None:
        raise not_found(f"robot model {model_id}", field)
    return row


def get_version(db: Session, version_id: int, field: str = "path.version_id") -> ParameterVersion:
    version = db.get(ParameterVersion, version_id)
    if version is None:
        raise not_found(f"parameter version {version_id}", field)
    return version


def get_rod(db: Session, rod_id: int) -> Rod:
    rod = db.get(Rod, rod_id)
    if rod is None:
        raise not_found(f"rod {rod_id}", "path.rod_id")
    return rod


def get_fixture(db: Session, fixture_id: int) -> Fixture:
    fixture = db.get(Fixture, fixture_id)
    if fixture is None:
        raise not_found(f"fixture {fixture_id}", "path.fixture_id")
    return fixture


def find_session(db: Session, session_id: int) -> MeasurementSession | None:
    return db.get(MeasurementSession, session_id)


def robot_of_cell(db: Session, cell_id: int) -> Robot | None:
    return db.scalar(select(Robot).where(Robot.cell_id == cell_id))


def robot_ids_of_cell(db: Session, cell_id: int) -> list[int]:
    return list(db.scalars(select(Robot.id).where(Robot.cell_id == cell_id)))


def current_rod(db: Session, cell_id: int) -> Rod | None:
    return db.scalar(select(Rod).where(Rod.cell_id == cell_id, Rod.is_current))


def current_fixture(db: Session, cell_id: int) -> Fixture | None:
    return db.scalar(select(Fixture).where(Fixture.cell_id == cell_id, Fixture.is_current))


def retire_rods(db: Session, cell_id: int) -> None:
    """The cell's rods are current no more (a new one is about to be)."""
    db.execute(update(Rod).where(Rod.cell_id == cell_id).values(is_current=False))


def retire_fixtures(db: Session, cell_id: int) -> None:
    db.execute(update(Fixture).where(Fixture.cell_id == cell_id).values(is_current=False))


def active_version(db: Session, robot_id: int) -> ParameterVersion | None:
    return db.scalar(
        select(ParameterVersion).where(
            ParameterVersion.robot_id == robot_id, ParameterVersion.status == "active"
        )
    )


def version_of_session(db: Session, session_id: int) -> ParameterVersion | None:
    """The newest candidate or active parameter version made from the session (None: none)."""
    return db.scalar(
        select(ParameterVersion)
        .where(
            ParameterVersion.session_id == session_id,
            ParameterVersion.status.in_(("candidate", "active")),
        )
        .order_by(ParameterVersion.id.desc())
        .limit(1)
    )


def last_version_number(db: Session, robot_id: int) -> int | None:
    return db.scalar(
        select(ParameterVersion.version)
        .where(ParameterVersion.robot_id == robot_id)
        .order_by(ParameterVersion.version.desc())
        .limit(1)
    )


def last_model_version(db: Session, name: str) -> int | None:
    return db.scalar(select(func.max(RobotModel.version)).where(RobotModel.name == name))


def preset_model(db: Session, key: str) -> RobotModel | None:
    """The newest stored description of preset ``key``, if stored."""
    return db.scalar(
        select(RobotModel)
        .where(RobotModel.name == key, RobotModel.source_kind == "preset")
        .order_by(RobotModel.version.desc())
        .limit(1)
    )


def cells_listing() -> Select[Any]:
    return select(Cell).order_by(Cell.id)


def robot_models_listing(name: str | None) -> Select[Any]:
    """Every version, newest first per name."""
    stmt = select(RobotModel).order_by(RobotModel.name, RobotModel.version.desc())
    if name is not None:
        stmt = stmt.where(RobotModel.name == name)
    return stmt


def robots_listing(cell_id: int | None) -> Select[Any]:
    stmt = select(Robot).order_by(Robot.id)
    return stmt if cell_id is None else stmt.where(Robot.cell_id == cell_id)


def rods_listing(cell_id: int | None) -> Select[Any]:
    stmt = select(Rod).order_by(Rod.id)
    return stmt if cell_id is None else stmt.where(Rod.cell_id == cell_id)


def fixtures_listing(cell_id: int | None) -> Select[Any]:
    stmt = select(Fixture).order_by(Fixture.id)
    return stmt if cell_id is None else stmt.where(Fixture.cell_id == cell_id)


def versions_listing(robot_id: int) -> Select[Any]:
    return (
        select(ParameterVersion)
        .where(ParameterVersion.robot_id == robot_id)
        .order_by(ParameterVersion.version.desc())
    )


def usernames(db: Session, ids: Iterable[int | None]) -> dict[int, str]:
    """id -> username of the given users (no query for none)."""
    wanted = {i for i in ids if i is not None}
    if not wanted:
        return {}
    rows = db.execute(select(User.id, User.username).where(User.id.in_(wanted)))
    return {int(uid): str(name) for uid, name in rows}


def latest_verdict(db: Session, version_id: int) -> RecordedVerdict | None:
    return db.scalar(
        select(RecordedVerdict)
        .where(RecordedVerdict.version_id == version_id)
        .order_by(RecordedVerdict.id.desc())
        .limit(1)
    )


def verdicts_of_recalibrations(db: Session, recal_ids: list[int]) -> list[RecordedVerdict]:
    """The recalibrations' recorded verdicts, oldest first, in one statement."""
    return list(
        db.scalars(
            select(RecordedVerdict)
            .where(RecordedVerdict.recalibration_id.in_(recal_ids))
            .order_by(RecordedVerdict.id)
        )
    )


def measuring_recalibration(db: Session, version_id: int) -> int | None:
    """The id of a recalibration whose candidate the version is, if any."""
    return db.scalar(
        select(Recalibration.id).where(Recalibration.candidate_version_id == version_id).limit(1)
    )
