"""``multical db backup|restore``: the SQLite database file, online; PostgreSQL via pg_dump.

SQLite backup uses the online backup API (``sqlite3.Connection.backup``) in one step: one
read transaction, so the copy is a consistent snapshot while the server goes on writing (WAL
readers do not block writers). The copy is written next to the target, checked with
``PRAGMA integrity_check`` and renamed into place. Backups, like the database, are created
with mode 0600; pg_dump gets the password in its environment (PGPASSWORD), never on its
command line.

Restore checks the backup (integrity, an Alembic revision these migrations know), refuses
while another process has the target database open (a server: stop it first; ``--force``
skips this check), keeps the current file as ``<file>.pre-restore``, and copies the backup
in through the same API. A backup from an older revision is migrated by the next
``multical serve``. The task-queue file (``queue.sqlite3``) is not part of the backup.
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import subprocess
from pathlib import Path

from sqlalchemy.engine import make_url

from app.db import create_private_file
from app.migrate import alembic_config


class BackupError(Exception):
    """A refusal with a message for the operator (the CLI exits 2)."""


def sqlite_file(url: str) -> Path | None:
    parsed = make_url(url)
    if parsed.get_backend_name() != "sqlite":
        return None
    if not parsed.database or parsed.database == ":memory:":
        raise BackupError("the database is in memory; nothing to back up")
    return Path(parsed.database)


def libpq_url(url: str) -> tuple[str, dict[str, str]]:
    """``postgresql+psycopg://...`` -> ``postgresql://...`` (what pg_dump understands) without
    its password, and the environment that gives libpq the password (PGPASSWORD): a
    command line is visible to every user of the host (``ps``), a process's environment
    only to its owner."""
    parsed = make_url(url).set(drivername="postgresql")
    env = {} if parsed.password is None else {"PGPASSWORD": str(parsed.password)}
    return parsed._replace(password=None).render_as_string(hide_password=False), env


def check_file(path: Path) -> str:
    """The backup's Alembic revision, after integrity_check; BackupError if it is unusable."""
    from alembic.script import ScriptDirectory

    if not path.is_file():
        raise BackupError(f"{path}: no such file")
    try:
        conn = sqlite3.connect(path)
        try:
            result = conn.execute("PRAGMA integrity_check").fetchall()
            rows = conn.execute("SELECT version_num FROM alembic_version").fetchall()
        finally:
            conn.close()
    except sqlite3.DatabaseError as exc:
        raise BackupError(f"{path}: not a MultiCal SQLite database ({exc})") from None
    if result != [("ok",)]:
        raise BackupError(f"{path}: integrity_check failed: {result[:5]}")
    if len(rows) != 1:
        raise BackupError(f"{path}: expected one Alembic revision, found {len(rows)}")
    revision = str(rows[0][0])
    script = ScriptDirectory.from_config(alembic_config("sqlite://"))
    try:
        if script.get_revision(revision) is None:
            raise KeyError(revision)
    except Exception:
        raise BackupError(
            f"{path}: revision {revision} is not one of this version's migrations "
            "(made by a newer MultiCal?)"
        ) from None
    return revision


def _copy(source: Path, target: Path) -> None:
    create_private_file(target)  # 0600 when new (a copy of the database)
    src = sqlite3.connect(source, timeout=30)
    dst = sqlite3.connect(target)
    try:
        src.backup(dst)  # all pages in one step: a consistent snapshot
    finally:
        dst.close()
        src.close()


def backup_sqlite(database: Path, out: Path, *, force: bool = False) -> str:
    if not database.is_file():
        raise BackupError(f"{database}: no such database file")
    if out.exists() and not force:
        raise BackupError(f"{out} exists; choose another path or pass --force")
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    partial.unlink(missing_ok=True)
    _copy(database, partial)
    try:
        revision = check_file(partial)
    except BackupError:
        partial.unlink(missing_ok=True)
        raise
    os.replace(partial, out)
    return revision


def _refuse_if_in_use(database: Path) -> None:
    """Leaving WAL needs the only connection: it fails while a server has the file open."""
    conn = sqlite3.connect(database, timeout=0.5, isolation_level=None)
    try:
        mode = conn.execute("PRAGMA journal_mode=DELETE").fetchone()[0]
    except sqlite3.OperationalError:
        mode = "locked"
    finally:
        conn.close()
    if mode != "delete":
        raise BackupError(
            f"{database} is in use (a running server?); stop it first, or pass --force"
        )


def restore_sqlite(backup: Path, database: Path, *, force: bool = False) -> str:
    revision = check_file(backup)
    database.parent.mkdir(parents=True, exist_ok=True)
    if database.exists():
        if not force:
            _refuse_if_in_use(database)
        keep = database.with_name(database.name + ".pre-restore")
        _copy(database, keep)
    _copy(backup, database)
    conn = sqlite3.connect(database)
    try:
        result = conn.execute("PRAGMA integrity_check").fetchall()
    finally:
        conn.close()
    if result != [("ok",)]:
        raise BackupError(f"{database}: integrity_check after restore failed: {result[:5]}")
    return revision


def backup_postgres(url: str, out: Path, *, force: bool = False) -> None:
    """pg_dump --format=custom, if pg_dump is installed; else BackupError with the command."""
    dsn, password_env = libpq_url(url)
    command = ["pg_dump", "--format=custom", "--file", str(out), dsn]
    shown = f"pg_dump --format=custom --file {out} '{make_url(url).set(drivername='postgresql')}'"
    if shutil.which("pg_dump") is None:
        raise BackupError(f"PostgreSQL: pg_dump is not installed; run on a host with it: {shown}")
    if out.exists() and not force:
        raise BackupError(f"{out} exists; choose another path or pass --force")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.unlink(missing_ok=True)  # pg_dump keeps an existing file's mode: a new one, 0600
    create_private_file(out)
    done = subprocess.run(
        command, capture_output=True, text=True, env={**os.environ, **password_env}
    )
    if done.returncode != 0:
        out.unlink(missing_ok=True)
        raise BackupError(f"pg_dump failed: {done.stderr.strip()[-500:]}")


def restore_postgres_guidance(url: str, backup: Path) -> str:
    target = make_url(url).set(drivername="postgresql")
    return (
        "PostgreSQL: restore with pg_restore after stopping every API process and worker: "
        f"pg_restore --clean --if-exists --no-owner --dbname '{target}' {backup}"
    )
