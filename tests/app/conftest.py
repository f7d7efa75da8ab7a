"""Fixtures for the service tests, on SQLite files and on PostgreSQL.

Each backend's database is built once per test session by ``alembic upgrade head``; each
test runs inside a wrapping transaction that is rolled back afterwards (the app's own commits
become savepoint releases), so tests see an empty database and leave nothing behind.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from appdbs import BACKENDS, drop_database, new_database
from fastapi.testclient import TestClient
from sqlalchemy import Connection, Engine
from sqlalchemy.orm import Session, sessionmaker

from app.auth import service as auth
from app.db import Database, make_engine
from app.main import create_app
from app.migrate import upgrade
from app.models import Cell, Fixture, Robot, Rod, User
from app.settings import Settings

TX90_LIMITS_OK_JOINTS = [0.0, 10.0, 80.0, 0.0, 30.0, 0.0]
FIXTURE_MM = [
    [0.0, 0.0, 0.0],
    [164.796, -1.234, -0.295],
    [82.1, 142.3, 0.4],
    [-82.4, 142.0, -0.2],
    [-164.9, 0.8, 0.1],
]


@pytest.fixture(scope="session", params=BACKENDS)
def backend(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture(scope="session")
def database_url(backend: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    url = new_database(backend, tmp_path_factory.mktemp(f"db-{backend}"))
    upgrade(url)
    yield url
    drop_database(url)


@pytest.fixture(scope="session")
def engine(database_url: str) -> Iterator[Engine]:
    eng = make_engine(database_url, pool_size=2)
    yield eng
    eng.dispose()


@pytest.fixture
def connection(engine: Engine) -> Iterator[Connection]:
    conn = engine.connect()
    outer = conn.begin()
    yield conn
    outer.rollback()
    conn.close()


@pytest.fixture
def db(connection: Connection) -> Iterator[Session]:
    """A session in the wrapping transaction, for arranging and asserting."""
    session = Session(bind=connection, join_transaction_mode="create_savepoint")
    yield session
    session.close()


def test_settings(database_url: str, **extra: Any) -> Settings:
    """In-process apps: no consumer (the worker's own connections would not see the test's
    uncommitted transaction); the queue file lives in a temporary data folder."""
    extra.setdefault("worker", "external")
    extra.setdefault("data_dir", Path(tempfile.mkdtemp(prefix="multical-test-")))
    return Settings(
        environment="test",
        secret_key="test-secret-0123456789abcdef",
        database_url=database_url,
        **extra,
    )


test_settings.__test__ = False  # type: ignore[attr-defined]


@pytest.fixture
def client(database_url: str, connection: Connection, engine: Engine) -> Iterator[TestClient]:
    database = Database(engine)
    bound = sessionmaker(
        bind=connection, join_transaction_mode="create_savepoint", expire_on_commit=False
    )
    database.read_sessions = database.write_sessions = bound
    app = create_app(test_settings(database_url), database)
    with TestClient(app) as c:
        yield c


@dataclass
class World:
    """Three operators (one per role, each with an API token) and two cells A and B, each
    with a TX90, a rod, a fixture and a gateway token."""

    users: dict[str, User] = field(default_factory=dict)
    tokens: dict[str, str] = field(default_factory=dict)
    cells: dict[str, Cell] = field(default_factory=dict)
    robots: dict[str, Robot] = field(default_factory=dict)
    gateway: dict[str, str] = field(default_factory=dict)

    def auth(self, who: str) -> dict[str, str]:
        token = self.tokens.get(who) or self.gateway[who]
        return {"Authorization": f"Bearer {token}"}


@pytest.fixture
def world(db: Session) -> World:
    from app.robots import service as robots
    from app.robots.schemas import RobotCreate

    w = World()
    for role in ("viewer", "operator", "admin"):
        user = auth.create_user(db, role, "password-" + role, role, None)
        _, secret = auth.create_api_token(db, user, "tests", None, None)
        w.users[role], w.tokens[role] = user, secret
    for name in ("A", "B"):
        cell = Cell(name=f"cell-{name}")
        db.add(cell)
        db.flush()
        robot = robots.create_robot(db, RobotCreate(cell_id=cell.id, name=f"tx90-{name}"))
        db.add(Rod(cell_id=cell.id, name="rod", l1_mm=125.0, l2_mm=500.0, gamma_deg=90.0))
        db.add(Fixture(cell_id=cell.id, name="plate", positions_mm=FIXTURE_MM, home_position=1))
        _, secret = auth.create_gateway_token(db, cell, "gw", None)
        w.cells[name], w.robots[name], w.gateway[name] = cell, robot, secret
    db.commit()
    return w
