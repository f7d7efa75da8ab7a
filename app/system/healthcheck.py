"""The container healthcheck: ``python -m app.system.healthcheck api|worker``.

``api``: ``GET /healthz`` on this container's port answers 200 (the app is up and its
database reachable). ``worker``: the worker's two dependencies answer, the database
(``SELECT 1``) and the queue storage (Redis ``PING``, or the SQLite queue file opens). A worker
has no port to ask; this tells a stopped dependency from a healthy plant, not a wedged
consumer (huey restarts dead consumer threads itself, and ``system.recover`` re-enqueues
whatever a dead process left). Exit 0 healthy, 1 unhealthy with the reason on stderr, 2 usage.
"""

from __future__ import annotations

import sys
import urllib.error
import urllib.request


def check_api(port: int, timeout_s: float = 3.0) -> str | None:
    url = f"http://127.0.0.1:{port}/healthz"
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as r:
            return None if r.status == 200 else f"{url}: HTTP {r.status}"
    except urllib.error.HTTPError as exc:
        return f"{url}: HTTP {exc.code} {exc.read()[:200].decode(errors='replace')}"
    except OSError as exc:
        return f"{url}: {exc}"


def check_worker() -> str | None:
    from sqlalchemy import text

    # imported here, not at the top: the api check (the image's HEALTHCHECK, every few
    # seconds) needs only urllib; only the worker check pays for the service stack
    from app.db import make_engine
    from app.queue import make_huey
    from app.settings import Settings

    settings = Settings()
    engine = make_engine(settings.resolved_database_url, pool_size=1)
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as exc:  # any driver error means unhealthy
        return f"database: {type(exc).__name__}: {exc}"
    finally:
        engine.dispose()
    try:
        from huey.storage import RedisStorage

        storage = make_huey(settings).storage
        if isinstance(storage, RedisStorage):
            storage.conn.ping()
        else:  # the SQLite queue file
            storage.queue_size()
    except Exception as exc:  # any client error means unhealthy
        return f"queue ({settings.queue_url or 'sqlite'}): {type(exc).__name__}: {exc}"
    return None


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or args[0] not in ("api", "worker"):
        print("usage: python -m app.system.healthcheck api|worker", file=sys.stderr)
        return 2
    if args[0] == "api":
        from app.settings import Settings  # the api check stays light (see check_worker)

        problem = check_api(Settings().port)
    else:
        problem = check_worker()
    if problem is not None:
        print(f"unhealthy: {problem}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
