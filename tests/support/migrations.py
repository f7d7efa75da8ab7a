"""Migration tests' set-up: a new database of either backend at the head revision with one
cell and one nominal TX90 in it; the test then downgrades, writes rows as the old schema
held them, and upgrades again."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from app.db import make_engine
from app.migrate import upgrade
from app.models import Cell
from app.robots import service as robots
from app.robots.schemas import RobotCreate
from tests.support.databases import drop_database, new_database


@dataclass
class MigratedCell:
    url: str
    engine: Engine
    cell_id: int
    robot_id: int


@contextmanager
def migrated_cell(backend: str, folder: Path) -> Iterator[MigratedCell]:
    """A new ``backend`` database, upgraded, with a cell and its robot; dropped afterwards."""
    url = new_database(backend, folder)
    engine = make_engine(url, pool_size=1)
    try:
        upgrade(url)
        with Session(engine) as db:
            cell = Cell(name="cell")
            db.add(cell)
            db.flush()
            robot = robots.create_robot(db, RobotCreate(cell_id=cell.id, name="tx90"))
            db.commit()
            at = MigratedCell(url, engine, cell.id, robot.id)
        yield at
    finally:
        engine.dispose()
        drop_database(url)
