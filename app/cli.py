"""``multical serve`` and ``multical admin ...``: registered through the ``multical.cli`` entry
point, so the library's CLI loads this module only for these commands. Heavy imports stay
inside the command functions."""

from __future__ import annotations

import argparse
import getpass
import os
import sys
from typing import Any


def register(sub: Any) -> None:
    """Add this package's subcommands to ``multical``'s subparsers."""
    s = sub.add_parser("serve", help="run the monitoring service (migrates the database first)")
    s.add_argument("--host", help="default MULTICAL_HOST or 127.0.0.1")
    s.add_argument("--port", type=int, help="default MULTICAL_PORT or 8000")
    s.add_argument("--no-migrate", action="store_true", help="skip `alembic upgrade head`")
    s.add_argument("--workers", type=int, default=1, help="uvicorn worker processes")
    s.add_argument("--log-level", default="info")
    s.set_defaults(func=cmd_serve)

    v = sub.add_parser(
        "viewer",
        help="run the 3D viewer (viser) for the API's /viser/ proxy (MULTICAL_VIEWER_URL)",
    )
    v.add_argument("--host", help="default MULTICAL_VIEWER_HOST or 127.0.0.1")
    v.add_argument("--port", type=int, help="default MULTICAL_VIEWER_PORT (0: any free port)")
    v.add_argument("--parent-pid", type=int, help="exit when this parent process is gone")
    v.set_defaults(func=cmd_viewer)

    w = sub.add_parser(
        "worker",
        help="run task-queue consumers (MULTICAL_QUEUE_URL; with MULTICAL_WORKER=external)",
    )
    w.add_argument("--threads", type=int, help="worker threads (default MULTICAL_WORKER_THREADS)")
    w.set_defaults(func=cmd_worker)

    admin = sub.add_parser("admin", help="bootstrap: users, cells and tokens (no server needed)")
    asub = admin.add_subparsers(dest="admin_command", required=True)
    u = asub.add_parser("create-user", help="create an operator account")
    u.add_argument("username")
    u.add_argument("--role", choices=["viewer", "operator", "admin"], default="admin")
    u.add_argument(
        "--password-stdin", action="store_true", help="read the password from standard input"
    )
    u.set_defaults(func=cmd_create_user)
    c = asub.add_parser("create-cell", help="create a robot cell")
    c.add_argument("name")
    c.set_defaults(func=cmd_create_cell)
    t = asub.add_parser(
        "create-token", help="print a new token: a cell's gateway token or a user's API token"
    )
    who = t.add_mutually_exclusive_group(required=True)
    who.add_argument("--cell", help="gateway token for this cell (name)")
    who.add_argument("--user", help="API token acting as this user")
    t.add_argument("--name", default="cli")
    t.add_argument(
        "--scope",
        choices=["full", "programming"],
        help="an API token's scope (default full): programming reaches only the offline-"
        "programming routes (docs/authorization.md); operators and admins only",
    )
    t.set_defaults(func=cmd_create_token)
    m = asub.add_parser("migrate", help="alembic upgrade head")
    m.set_defaults(func=cmd_migrate)

    dbp = sub.add_parser("db", help="back up or restore the database (docs/operations.md)")
    dsub = dbp.add_subparsers(dest="db_command", required=True)
    b = dsub.add_parser("backup", help="SQLite: online copy, checked; PostgreSQL: pg_dump")
    b.add_argument("path", help="the backup file to write")
    b.add_argument("--force", action="store_true", help="overwrite an existing file")
    b.set_defaults(func=cmd_db_backup)
    r = dsub.add_parser("restore", help="SQLite: replace the database with a checked backup")
    r.add_argument("path", help="a file made by `multical db backup`")
    r.add_argument(
        "--force", action="store_true", help="skip the check that no server has the file open"
    )
    r.set_defaults(func=cmd_db_restore)

    from app.demo import register as register_demo  # `multical demo`: the live demo plant

    register_demo(sub)


def _settings() -> Any:
    from pydantic import ValidationError

    # here, not at the top: a command loads only the part of the service it runs
    from app.settings import Settings

    try:
        return Settings()
    except ValidationError as exc:
        raise SystemExit(f"multical: error: {exc.errors()[0]['msg']}") from None


def cmd_migrate(args: argparse.Namespace) -> int:
    # here, not at the top: a command loads only the part of the service it runs
    from app.migrate import upgrade

    settings = _settings()
    upgrade(settings.resolved_database_url)
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    # here, not at the top: a command loads only the part of the service it runs
    from app.migrate import upgrade
    from app.viewer.child import ViewerChild

    settings = _settings()
    # the embedded default: one viewer child for the server, however many workers it forks
    child = ViewerChild() if settings.viewer_enabled and not settings.viewer_url else None
    if child is not None:
        os.environ.update(child.env())  # the app factory's Settings() reads them
    try:
        if not args.no_migrate:
            upgrade(settings.resolved_database_url)
        host = args.host or settings.host
        port = settings.port if args.port is None else args.port
        print(f"multical: serving on http://{host}:{port} (docs at /docs)", file=sys.stderr)
        uvicorn.run(
            "app.main:factory",
            factory=True,
            host=host,
            port=port,
            workers=args.workers,
            log_level=args.log_level,
            proxy_headers=False,  # X-Forwarded-For only from MULTICAL_TRUSTED_PROXIES (app.main)
        )
    finally:
        if child is not None:
            child.stop()
    return 0


def cmd_viewer(args: argparse.Namespace) -> int:
    """The viser server behind the API's proxy (app.viewer.process) until SIGTERM."""
    if args.parent_pid is not None:  # serve's child: let the server start first on a busy host
        os.nice(5)
    # here, not at the top: a command loads only the part of the service it runs
    from app.viewer.access import development_key_refusal

    settings = _settings()
    refusal = development_key_refusal(settings, os.environ)
    if refusal is not None:
        raise SystemExit(f"multical: error: {refusal}")
    from app.viewer.process import run  # viser: only for a viewer that runs

    host = args.host or settings.viewer_host
    port = settings.viewer_port if args.port is None else args.port
    return run(settings, host, port, args.parent_pid)


def cmd_worker(args: argparse.Namespace) -> int:
    """A huey consumer in this process: the recovery sweep first, then tasks until SIGINT
    (finish running tasks) or SIGTERM (stop now)."""
    import logging

    # here, not at the top: a command loads only the part of the service it runs
    from app import clock
    from app.queue import Queue
    from app.system import redact
    from app.system.tasks import recover

    redact.install()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    settings = _settings()
    clock.install(clock.from_file(settings.clock_file))
    clock.install_wall(clock.wall_from_file(settings.wall_clock_file))
    queue = Queue(settings)
    threads = args.threads or settings.worker_threads
    if threads < 1:
        print("multical: error: --threads: give at least 1", file=sys.stderr)
        return 2
    recover(queue.context)
    where = settings.queue_url or str(settings.data_dir / "queue.sqlite3")
    print(f"multical: worker with {threads} thread(s) on {where}", file=sys.stderr)
    queue.consumer(threads, embedded=False).run()
    return 0


def _database() -> Any:
    # here, not at the top: a command loads only the part of the service it runs
    from app.db import Database, make_engine

    settings = _settings()
    database = Database(make_engine(settings.resolved_database_url, pool_size=1))
    return database


def cmd_create_user(args: argparse.Namespace) -> int:
    # here, not at the top: a command loads only the part of the service it runs
    from app.auth import passwords, service
    from app.db import unit_of_work
    from app.errors import ProblemError

    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\n")
    else:
        password = getpass.getpass(f"password for {args.username}: ")
    refused = passwords.problem(password, args.username)
    if refused:
        print(f"multical: error: password: {refused}", file=sys.stderr)
        return 2
    database = _database()
    try:
        with unit_of_work(database) as db:
            user = service.create_user(db, args.username, password, args.role, None)
            print(f"created {user.role} {user.username!r} (id {user.id})")
    except ProblemError as exc:
        print(f"multical: error: {exc.field}: {exc.detail}", file=sys.stderr)
        return 2
    finally:
        database.engine.dispose()
    return 0


def cmd_create_cell(args: argparse.Namespace) -> int:
    from sqlalchemy.exc import IntegrityError

    # here, not at the top: a command loads only the part of the service it runs
    from app.db import unit_of_work
    from app.models import Cell

    database = _database()
    try:
        with unit_of_work(database) as db:
            cell = Cell(name=args.name)
            db.add(cell)
            db.flush()
            print(f"created cell {cell.name!r} (id {cell.id})")
    except IntegrityError:
        print(f"multical: error: cell {args.name!r} exists already", file=sys.stderr)
        return 2
    finally:
        database.engine.dispose()
    return 0


def cmd_create_token(args: argparse.Namespace) -> int:
    from sqlalchemy import select

    # here, not at the top: a command loads only the part of the service it runs
    from app.auth import service
    from app.db import unit_of_work
    from app.errors import ProblemError
    from app.models import Cell, User

    if args.cell is not None and args.scope is not None:
        print("multical: error: --scope: a gateway token has no scope; use --user", file=sys.stderr)
        return 2
    database = _database()
    try:
        with unit_of_work(database) as db:
            if args.cell is not None:
                cell = db.scalar(select(Cell).where(Cell.name == args.cell))
                if cell is None:
                    print(f"multical: error: --cell: no cell {args.cell!r}", file=sys.stderr)
                    return 2
                _, secret = service.create_gateway_token(db, cell, args.name, None)
            else:
                user = db.scalar(select(User).where(User.username == args.user))
                if user is None:
                    print(f"multical: error: --user: no user {args.user!r}", file=sys.stderr)
                    return 2
                try:
                    _, secret = service.create_api_token(
                        db, user, args.name, None, None, args.scope or "full"
                    )
                except ProblemError as exc:
                    print(f"multical: error: --scope: {exc.detail}", file=sys.stderr)
                    return 2
    finally:
        database.engine.dispose()
    print(secret)
    return 0


def cmd_db_backup(args: argparse.Namespace) -> int:
    from pathlib import Path

    # here, not at the top: a command loads only the part of the service it runs
    from app.system import backup

    url = _settings().resolved_database_url
    out = Path(args.path)
    try:
        database = backup.sqlite_file(url)
        if database is None:
            backup.backup_postgres(url, out, force=args.force)
            print(f"backed up PostgreSQL to {out} (pg_dump custom format)")
            return 0
        revision = backup.backup_sqlite(database, out, force=args.force)
    except backup.BackupError as exc:
        print(f"multical: error: {exc}", file=sys.stderr)
        return 2
    print(f"backed up {database} to {out} ({out.stat().st_size} bytes, revision {revision})")
    return 0


def cmd_db_restore(args: argparse.Namespace) -> int:
    from pathlib import Path

    # here, not at the top: a command loads only the part of the service it runs
    from app.system import backup

    url = _settings().resolved_database_url
    source = Path(args.path)
    try:
        database = backup.sqlite_file(url)
        if database is None:
            print(
                f"multical: error: {backup.restore_postgres_guidance(url, source)}", file=sys.stderr
            )
            return 2
        revision = backup.restore_sqlite(source, database, force=args.force)
    except backup.BackupError as exc:
        print(f"multical: error: {exc}", file=sys.stderr)
        return 2
    print(f"restored {source} into {database} (revision {revision}; `multical serve` migrates)")
    return 0
