"""Engines and sessions: SQLite (WAL) by default, PostgreSQL through the same URL.

Every SQLite connection gets WAL, foreign keys and a busy timeout. Transactions on SQLite are
begun by us (the driver's own implicit BEGIN is turned off) so that writing requests can take
the write lock up front (``BEGIN IMMEDIATE``): a deferred transaction that reads and then
writes fails at once with "database is locked" when another writer got in between, whatever
the busy timeout says. Within one process, writers also queue on a lock before they take a
connection: SQLite's busy handler polls with growing sleeps and lets some waiters starve past
any timeout under many concurrent writers, while the lock hands the database over at once, in
arrival order. It is an asyncio lock, so waiting requests hold no worker thread.

On either database a request also takes one of as many session slots as the pool has
connections (``pool_size`` + ``max_overflow``) before it opens its session, and keeps it until
the session is closed. A request's session keeps its connection across the several worker
threads FastAPI runs it on (dependencies, the endpoint, the commit), handing each thread back
in between; without the slots, more concurrent requests than connections could leave every
worker thread blocked on the pool while the connections' holders wait for a thread to finish
in: nothing moved until the pool timeout (then 503). With them, extra requests wait in the
event loop, holding neither a thread nor a connection.
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager, contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, exc
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import QueuePool

WRITE_LOCK_OPTION = "multical_sqlite_begin"
PING_AFTER_IDLE_S = 1.0
_IDLE_SINCE = "multical_idle_since"


def is_sqlite(url: str) -> bool:
    return make_url(url).get_backend_name() == "sqlite"


def create_private_file(path: Path) -> None:
    """Create ``path`` empty with mode 0600 unless it exists: the database holds password
    hashes and tokens' hashes. SQLite gives the -wal and -shm files it makes beside a
    database the database file's mode, and an empty file is an empty database."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return
    os.close(fd)


def make_engine(
    url: str,
    *,
    busy_timeout_s: float = 30.0,
    pool_size: int = 10,
    ping_after_idle_s: float = PING_AFTER_IDLE_S,
) -> Engine:
    """An engine for ``url``; creates the SQLite file's folder if needed. A PostgreSQL
    connection is pinged when it is checked out after more than ``ping_after_idle_s`` in the
    pool (``_install_ping``)."""
    if is_sqlite(url):
        database = make_url(url).database
        if database and database != ":memory:":
            Path(database).parent.mkdir(parents=True, exist_ok=True)
            create_private_file(Path(database))
        engine = create_engine(
            url,
            connect_args={"timeout": busy_timeout_s, "check_same_thread": False},
            pool_size=pool_size,
            max_overflow=2 * pool_size,
        )
        _install_sqlite_hooks(engine, busy_timeout_s)
        return engine
    engine = create_engine(url, pool_size=pool_size, max_overflow=2 * pool_size)
    _install_ping(engine, ping_after_idle_s)
    return engine


def _install_ping(engine: Engine, after_idle_s: float) -> None:
    """Pessimistic disconnect handling, but only for a connection that sat in the pool for
    more than ``after_idle_s``: SQLAlchemy's ``pool_pre_ping`` pings at every checkout, one
    round trip more per request (the gateway's heartbeat is one statement). A database that
    restarted, or dropped the connection, did so while the connection was idle; one that was
    used a moment ago is taken as it is, and if it turns out dead the statement fails as a
    disconnect: SQLAlchemy invalidates the pool, and the gateway's units run once more on a
    fresh connection (``app.gateway.endpoints._unit``)."""

    @event.listens_for(engine, "checkin")
    def _idle_from(_dbapi_conn: Any, record: Any) -> None:
        record.info[_IDLE_SINCE] = time.monotonic()

    @event.listens_for(engine, "checkout")
    def _ping_if_idle(dbapi_conn: Any, record: Any, _proxy: Any) -> None:
        since = record.info.get(_IDLE_SINCE)  # None: connected for this checkout
        if since is None or time.monotonic() - since <= after_idle_s:
            return
        dialect = engine.dialect
        try:
            dialect.do_ping(dbapi_conn)
        except dialect.loaded_dbapi.Error as err:
            if dialect.is_disconnect(err, dbapi_conn, None):
                raise exc.DisconnectionError(f"ping after idle: {err}") from err  # reconnects
            raise


def _install_sqlite_hooks(engine: Engine, busy_timeout_s: float) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        dbapi_conn.isolation_level = None  # we emit BEGIN ourselves (see module docstring)
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute(f"PRAGMA busy_timeout={int(busy_timeout_s * 1000)}")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        mode = conn.get_execution_options().get(WRITE_LOCK_OPTION, "DEFERRED")
        if mode:  # "": no transaction (statement_engine)
            conn.exec_driver_sql(f"BEGIN {mode}")


def writer_engine(engine: Engine) -> Engine:
    """The same pool, but SQLite transactions take the write lock at BEGIN."""
    if engine.dialect.name != "sqlite":
        return engine
    return engine.execution_options(**{WRITE_LOCK_OPTION: "IMMEDIATE"})


def statement_engine(engine: Engine) -> Engine:
    """The same pool, without a transaction around the statements: for a unit of one
    statement, atomic on its own (PostgreSQL: autocommit, no BEGIN and COMMIT round trips;
    SQLite: no BEGIN, the statement takes the write lock it needs itself)."""
    if engine.dialect.name == "sqlite":
        return engine.execution_options(**{WRITE_LOCK_OPTION: ""})
    return engine.execution_options(isolation_level="AUTOCOMMIT")


def pool_capacity(engine: Engine) -> int | None:
    """The most connections the engine's pool hands out at once (None: no such limit)."""
    pool = engine.pool
    if not isinstance(pool, QueuePool):
        return None
    overflow = int(pool._max_overflow)
    return None if overflow < 0 else pool.size() + overflow


class Database:
    """The app's engine and two session factories: readers, and writers (SQLite: IMMEDIATE).

    ``max_sessions``: request sessions open at once (default: the pool's capacity)."""

    def __init__(self, engine: Engine, max_sessions: int | None = None) -> None:
        self.engine = engine
        self.read_sessions = sessionmaker(bind=engine, expire_on_commit=False)
        self.write_sessions = sessionmaker(bind=writer_engine(engine), expire_on_commit=False)
        self._own = (self.read_sessions, self.write_sessions)
        self._statement_sessions = sessionmaker(
            bind=statement_engine(engine), expire_on_commit=False
        )
        self._serialise_writers = engine.dialect.name == "sqlite"
        self._write_lock: asyncio.Lock | None = None
        self.max_sessions = max_sessions if max_sessions is not None else pool_capacity(engine)
        self._slots: asyncio.Semaphore | None = None

    @asynccontextmanager
    async def turn(self, *, write: bool) -> AsyncIterator[None]:
        """Hold while a request's session is open: the write turn for writers, then a session
        slot (see the module docstring)."""
        if write:
            async with self.write_turn(), self._slot():
                yield
            return
        async with self._slot():
            yield

    @asynccontextmanager
    async def _slot(self) -> AsyncIterator[None]:
        if self.max_sessions is None:
            yield
            return
        if self._slots is None:
            self._slots = asyncio.Semaphore(self.max_sessions)  # bound to the serving loop
        async with self._slots:
            yield

    @asynccontextmanager
    async def write_turn(self) -> AsyncIterator[None]:
        """Hold while a writing transaction runs (SQLite: one writer at a time anyway)."""
        if not self._serialise_writers:
            yield
            return
        if self._write_lock is None:
            self._write_lock = asyncio.Lock()  # bound to the serving event loop
        async with self._write_lock:
            yield

    def session(self, *, write: bool) -> Session:
        return (self.write_sessions if write else self.read_sessions)()

    def statement_session(self, *, write: bool) -> Session:
        """A session for a unit of exactly one statement (``statement_engine``: no BEGIN or
        COMMIT of its own); a request's session as above once the factories were replaced
        (a test that binds them to its own connection)."""
        if (self.read_sessions, self.write_sessions) == self._own:
            return self._statement_sessions()
        return self.session(write=write)


@contextmanager
def unit_of_work(database: Database) -> Iterator[Session]:
    """A task's or a command's transaction: commit on success, roll back on error (requests
    get theirs from ``app.deps.SessionDep``). Services and repositories never commit."""
    with database.write_sessions() as session:
        try:
            yield session
            session.commit()
        except BaseException:
            session.rollback()
            raise
