"""Gateway ingest throughput: readings per second through a running uvicorn (``multical
serve``, one process, the embedded default) with 1, 10 and 50 concurrent gateway clients
(httpx, one thread and one cell each), on SQLite and on PostgreSQL, side by side with a
baseline of raw SQLAlchemy Core inserts of the same rows into the same database in the same
run.

Each client posts batches of ``--batch`` readings (one Idempotency-Key per batch) to its own
cell's running job until ``--readings`` have been stored in all; the rate is stored readings
over wall time, from the first post to the last answer. Every configuration checks afterwards
that the database holds exactly the readings acknowledged (none lost, none twice). The
clients run on the same 2-core machine as the server, so they take CPU from it: the figures
are a lower bound for a server on its own machine.

    .venv/bin/python bench/ingest.py                 # both databases
    .venv/bin/python bench/ingest.py --quick         # a smoke run
    .venv/bin/python bench/ingest.py --backends sqlite
"""

from __future__ import annotations

import argparse
import os
import platform
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import create_engine, func, insert, select, text
from sqlalchemy.engine import make_url

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.auth import service as auth  # noqa: E402
from app.db import Database, make_engine  # noqa: E402
from app.jobs.schemas import JobCreate, TargetIn  # noqa: E402
from app.jobs.service import create as create_job  # noqa: E402
from app.migrate import upgrade  # noqa: E402
from app.models import Cell, Fixture, Reading, Rod, utcnow  # noqa: E402
from app.models.jobs import JobState  # noqa: E402
from app.robots.schemas import RobotCreate  # noqa: E402
from app.robots.service import create_robot  # noqa: E402

PG_URL = os.environ.get(
    "MULTICAL_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
FIXTURE_MM = [[0, 0, 0], [164.8, -1.2, -0.3], [82.1, 142.3, 0.4], [-82.4, 142, -0.2], [-165, 1, 0]]
TARGETS_PER_JOB = 10


def new_database(backend: str, folder: Path) -> str:
    if backend == "sqlite":
        return f"sqlite:///{folder / 'bench.sqlite3'}"
    name = f"multical_bench_{uuid.uuid4().hex[:8]}"
    admin = create_engine(PG_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    admin.dispose()
    return make_url(PG_URL).set(database=name).render_as_string(hide_password=False)


def drop_database(url: str) -> None:
    if make_url(url).get_backend_name() != "postgresql":
        return
    admin = create_engine(PG_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'DROP DATABASE IF EXISTS "{make_url(url).database}" WITH (FORCE)'))
    admin.dispose()


def populate(url: str, n_cells: int) -> list[dict[str, Any]]:
    """Cells with a TX90, rod, fixture, gateway token and one running job each."""
    database = Database(make_engine(url, pool_size=1))
    cells = []
    with database.write_sessions.begin() as db:
        for i in range(n_cells):
            cell = Cell(name=f"bench-{i}")
            db.add(cell)
            db.flush()
            create_robot(db, RobotCreate(cell_id=cell.id, name="tx90"))
            db.add(Rod(cell_id=cell.id, name="rod", l1_mm=125, l2_mm=500, gamma_deg=90))
            db.add(Fixture(cell_id=cell.id, name="plate", positions_mm=FIXTURE_MM))
            db.flush()
            body = JobCreate(
                cell_id=cell.id,
                targets=[
                    TargetIn(joints_deg=[k * 3.0, 10, 80, 0, 30, 0]) for k in range(TARGETS_PER_JOB)
                ],
            )
            job = create_job(db, body, None)
            job.state, job.dispatched_at = JobState.RUNNING, utcnow()
            _, token = auth.create_gateway_token(db, cell, "bench", None)
            db.flush()
            targets = [t.id for t in db.scalars(select_targets(job.id))]
            cells.append(
                {"cell_id": cell.id, "job_id": job.id, "session_id": job.session_id,
                 "token": token, "targets": targets}
            )  # fmt: skip
    database.engine.dispose()
    return cells


def select_targets(job_id: int) -> Any:
    from app.models import JobTarget

    return select(JobTarget).where(JobTarget.job_id == job_id).order_by(JobTarget.seq)


def batch_body(cell: dict[str, Any], size: int, seq: int) -> list[dict[str, Any]]:
    targets = cell["targets"]
    return [
        {
            "target_id": targets[(seq + k) % len(targets)],
            "joints_deg": [k * 0.01, 10.0, 80.0, 0.0, 30.0, 0.0],
            "displacement_mm": [0.01, -0.02, 0.001 * (k % 100)],
            "measured_at": "2026-12-12T06:00:00Z",
        }
        for k in range(size)
    ]


class Server:
    def __init__(self, url: str, folder: Path) -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        env = dict(os.environ, MULTICAL_DATABASE_URL=url, MULTICAL_DATA_DIR=str(folder))
        env.update(MULTICAL_ENVIRONMENT="test", MULTICAL_SECRET_KEY="bench-secret-0123456789")
        self.base = f"http://127.0.0.1:{self.port}"
        self.log = open(folder / "server.log", "w")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "multical.cli", "serve", "--port", str(self.port),
             "--no-migrate", "--log-level", "warning"],
            env=env, stdout=self.log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        for _ in range(600):
            try:
                if httpx.get(self.base + "/healthz", timeout=1).status_code == 200:
                    return
            except httpx.HTTPError:
                time.sleep(0.1)
        raise RuntimeError("server did not start")

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=30)
        self.log.close()


def run_clients(
    base: str, cells: list[dict[str, Any]], n_clients: int, total: int, batch: int, tag: str
) -> dict[str, Any]:
    per_client = max(1, total // (n_clients * batch))
    acknowledged = [0] * n_clients
    errors: list[str] = []
    barrier = threading.Barrier(n_clients + 1)

    def client(i: int) -> None:
        cell = cells[i]
        bodies = [batch_body(cell, batch, s) for s in range(per_client)]
        with httpx.Client(
            base_url=base, headers={"Authorization": f"Bearer {cell['token']}"}, timeout=120
        ) as c:
            c.get("/api/v1/gateway/status")  # connect before the clock starts
            barrier.wait()
            for s, body in enumerate(bodies):
                r = c.post(
                    f"/api/v1/gateway/jobs/{cell['job_id']}/readings",
                    json=body,
                    headers={"Idempotency-Key": f"{tag}-{i}-{s}"},
                )
                if r.status_code != 201:
                    errors.append(f"{r.status_code} {r.text[:200]}")
                    continue
                acknowledged[i] += r.json()["stored"]

    threads = [threading.Thread(target=client, args=(i,)) for i in range(n_clients)]
    for t in threads:
        t.start()
    barrier.wait()
    start = time.perf_counter()
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - start
    return {
        "readings": sum(acknowledged),
        "posts": per_client * n_clients,
        "seconds": elapsed,
        "errors": errors,
    }


def raw_inserts(url: str, cells: list[dict[str, Any]], total: int, batch: int) -> dict[str, Any]:
    """Baseline: the same rows by SQLAlchemy Core executemany, one transaction per batch,
    one connection, no HTTP, no validation, no idempotency record."""
    engine = make_engine(url, pool_size=1)
    cell = cells[0]
    n_batches = max(1, total // batch)
    rows = [
        [
            {
                "session_id": cell["session_id"],
                "job_id": cell["job_id"],
                "target_id": r["target_id"],
                "position": 1,
                "joints_deg": r["joints_deg"],
                "displacement_mm": r["displacement_mm"],
                "measured_at": utcnow(),
            }
            for r in batch_body(cell, batch, s)
        ]
        for s in range(n_batches)
    ]
    start = time.perf_counter()
    for chunk in rows:
        with engine.begin() as conn:
            conn.execute(insert(Reading).returning(Reading.id, sort_by_parameter_order=True), chunk)
    elapsed = time.perf_counter() - start
    engine.dispose()
    return {"readings": n_batches * batch, "posts": n_batches, "seconds": elapsed, "errors": []}


def stored(url: str) -> int:
    engine = make_engine(url, pool_size=1)
    with engine.connect() as conn:
        n = conn.scalar(select(func.count()).select_from(Reading)) or 0
    engine.dispose()
    return int(n)


def bench_backend(backend: str, args: argparse.Namespace) -> list[dict[str, Any]]:
    folder = Path(tempfile.mkdtemp(prefix=f"multical-bench-{backend}-"))
    url = new_database(backend, folder)
    rows = []
    try:
        upgrade(url)
        cells = populate(url, max(args.clients))
        server = Server(url, folder)
        try:
            expected = 0
            warm = run_clients(server.base, cells, 1, args.batch * 5, args.batch, "warm")
            expected += warm["readings"]
            configs = [(n, args.batch) for n in args.clients] + [(1, 1)]
            for n_clients, batch in configs:
                total = args.readings if batch > 1 else args.readings // 20
                res = run_clients(
                    server.base, cells, n_clients, total, batch, f"c{n_clients}b{batch}"
                )
                expected += res["readings"]
                rows.append({"backend": backend, "how": "HTTP", "clients": n_clients,
                             "batch": batch, **res})  # fmt: skip
                print_row(rows[-1])
        finally:
            server.stop()
        base = raw_inserts(url, cells, args.readings, args.batch)
        expected += base["readings"]
        rows.append({"backend": backend, "how": "raw SQLAlchemy", "clients": 1,
                     "batch": args.batch, **base})  # fmt: skip
        print_row(rows[-1])
        n = stored(url)
        assert n == expected, f"{backend}: {n} readings stored, {expected} acknowledged"
        print(
            f"  {backend}: {n} readings in the database = {expected} acknowledged", file=sys.stderr
        )
    finally:
        drop_database(url)
    return rows


def print_row(r: dict[str, Any]) -> None:
    rate = r["readings"] / r["seconds"]
    print(
        f"  {r['backend']:<10} {r['how']:<15} clients {r['clients']:>2} batch {r['batch']:>4}: "
        f"{r['readings']:>6} readings in {r['seconds']:6.2f} s = {rate:8.0f} readings/s "
        f"({len(r['errors'])} errors)",
        file=sys.stderr,
    )
    for e in r["errors"][:3]:
        print("    error:", e, file=sys.stderr)


def table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| database | path | clients | readings/post | readings | s | readings/s | posts/s |"
        " non-201 |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r['backend']} | {r['how']} | {r['clients']} | {r['batch']} | {r['readings']} | "
            f"{r['seconds']:.2f} | {r['readings'] / r['seconds']:.0f} | "
            f"{r['posts'] / r['seconds']:.0f} | {len(r['errors'])} |"
        )
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backends", nargs="+", default=["sqlite", "postgresql"])
    p.add_argument("--clients", nargs="+", type=int, default=[1, 10, 50])
    p.add_argument("--readings", type=int, default=50_000, help="per configuration")
    p.add_argument("--batch", type=int, default=100, help="readings per post")
    p.add_argument("--quick", action="store_true", help="5 000 readings per configuration")
    args = p.parse_args()
    if args.quick:
        args.readings = 5_000
    started = time.time()
    rows = []
    for backend in args.backends:
        rows += bench_backend(backend, args)
    print(table(rows))
    load = os.getloadavg()
    print(
        f"\n- {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime(started))}, "
        f"{time.time() - started:.0f} s; {os.cpu_count()} CPUs; Python "
        f"{platform.python_version()}; load average at the end {load[0]:.2f} / {load[1]:.2f}"
    )
    return 1 if any(r["errors"] for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
