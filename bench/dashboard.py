"""Dashboard page and data-endpoint times on a large fleet, against baselines in the same run.

    .venv/bin/python bench/dashboard.py            # prints the table
    .venv/bin/python bench/dashboard.py --write    # also records it in docs/benchmarks.md

A throwaway SQLite file (built by ``alembic upgrade head``) gets 200 cells, each with a TX90
and a year of daily checks (73 000 check jobs and results), and 20 open alarms, by SQLAlchemy
bulk inserts. Then, in process through the ASGI app (Starlette's TestClient, a logged-in
cookie): the fleet page, a robot page and the trend endpoint, each timed as the median of
several requests; side by side with the fleet data gathered the obvious way (a few queries per
cell, ``fleet_naive`` here) against the one statement the page uses (``queries.fleet``),
and a static file through the same app as the floor.
"""

from __future__ import annotations

import argparse
import datetime as dt
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import insert, select

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
DOC = ROOT / "docs" / "benchmarks.md"
MARKER = "<!-- BEGIN bench/run.py --write"
N_CELLS, DAYS, N_ALARMS = 200, 365, 20


def seed(url: str) -> int:
    """Fill the database; returns one robot id."""
    from app.auth import service as auth
    from app.db import Database, make_engine, unit_of_work
    from app.models import Alarm, Cell, CheckResult, CheckSet, Job, ParameterVersion, Robot
    from multical.robots import preset

    database = Database(make_engine(url))
    rows = preset("staubli_tx90").mdh_rows()
    limits = [[-180.0, 180.0]] * 6
    now = dt.datetime.now(dt.UTC)
    with unit_of_work(database) as db:
        auth.create_user(db, "bench", "bench-password", "admin", None)
        db.execute(insert(Cell), [{"name": f"cell-{i:03d}"} for i in range(N_CELLS)])
        cells = list(db.scalars(select(Cell.id).order_by(Cell.id)))
        db.execute(
            insert(Robot),
            [{"cell_id": c, "name": f"tx90-{c}", "model": "staubli_tx90", "nominal_mdh": rows,
              "joint_limits_deg": limits} for c in cells],
        )  # fmt: skip
        robots = dict(db.execute(select(Robot.cell_id, Robot.id)).all())
        db.execute(
            insert(ParameterVersion),
            [{"robot_id": r, "version": 1, "status": "active", "mdh": rows, "result": {}}
             for r in robots.values()],
        )  # fmt: skip
        versions = dict(db.execute(select(ParameterVersion.robot_id, ParameterVersion.id)).all())
        db.execute(
            insert(CheckSet),
            [{"robot_id": r, "parameter_version_id": versions[r], "position": 1,
              "targets_deg": [[0.0] * 6]} for r in robots.values()],
        )  # fmt: skip
        sets = dict(db.execute(select(CheckSet.robot_id, CheckSet.id)).all())
        for c in cells:
            r = robots[c]
            db.execute(
                insert(Job),
                [{"cell_id": c, "robot_id": r, "kind": "check", "state": "completed",
                  "position": 1, "plan": {}} for _ in range(DAYS)],
            )  # fmt: skip
        jobs: dict[int, list[int]] = {}
        for job_id, robot_id in db.execute(select(Job.id, Job.robot_id).order_by(Job.id)):
            jobs.setdefault(robot_id, []).append(job_id)
        for c in cells:
            r = robots[c]
            db.execute(
                insert(CheckResult),
                [{"robot_id": r, "cell_id": c, "job_id": j, "check_set_id": sets[r],
                  "robot_drift_mm": 0.02 + 0.0008 * d + 0.01 * ((d * 7919) % 13) / 13,
                  "device_offset_mm": 0.01, "spread_mm": 0.005, "tcp_error_max_mm": 0.05,
                  "evaluated_at": now - dt.timedelta(days=DAYS - d)}
                 for d, j in enumerate(jobs[r])],
            )  # fmt: skip
        db.execute(
            insert(Alarm),
            [{"cell_id": cells[i * 7], "robot_id": robots[cells[i * 7]], "kind": "robot",
              "level": "alarm" if i % 2 else "warning", "state": "raised",
              "message": "drift", "value_mm": 0.4} for i in range(N_ALARMS)],
        )  # fmt: skip
    database.engine.dispose()
    return int(robots[cells[0]])


def median_ms(fn: Callable[[], object], rounds: int) -> float:
    fn()  # warm
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def fleet_naive(db: Any) -> list[Any]:
    """The fleet page's data the obvious way, a few queries per cell (the baseline)."""
    from app.dashboard.queries import OPEN_STATES, SPARK_N, FleetRow
    from app.models import Alarm, Cell, CheckResult, Robot

    out = []
    for cell in db.scalars(select(Cell).order_by(Cell.name)):
        robot = db.scalar(select(Robot).where(Robot.cell_id == cell.id))
        row = FleetRow(cell, robot)
        if robot is not None:
            checks = list(
                db.scalars(
                    select(CheckResult)
                    .where(CheckResult.robot_id == robot.id, CheckResult.is_baseline.is_(False))
                    .order_by(CheckResult.evaluated_at.desc())
                    .limit(SPARK_N)
                )
            )[::-1]
            row.last_check = checks[-1] if checks else None
            row.drift_mm = [c.robot_drift_mm or 0.0 for c in checks]
        alarms = list(
            db.scalars(select(Alarm).where(Alarm.cell_id == cell.id, Alarm.state.in_(OPEN_STATES)))
        )
        row.open_alarms = len(alarms)
        levels = {a.level for a in alarms}
        row.worst_open = "alarm" if "alarm" in levels else ("warning" if levels else None)
        out.append(row)
    return out


def run(rounds: int) -> list[tuple[str, float, str]]:
    from fastapi.testclient import TestClient

    from app.dashboard import queries
    from app.db import Database, make_engine
    from app.main import create_app
    from app.migrate import upgrade
    from app.settings import Settings

    tmp = Path(tempfile.mkdtemp(prefix="bench-dashboard-"))
    url = f"sqlite:///{tmp / 'bench.sqlite3'}"
    upgrade(url)
    t0 = time.perf_counter()
    robot_id = seed(url)
    print(f"seeded {N_CELLS} cells x {DAYS} checks in {time.perf_counter() - t0:.1f} s")
    settings = Settings(database_url=url, data_dir=tmp, worker="external", viewer_enabled=False)
    database = Database(make_engine(url))
    out: list[tuple[str, float, str]] = []

    def page_fleet(db: Any) -> list[Any]:  # the fleet page's call, with the settings' times
        now = dt.datetime.now(dt.UTC)
        timeout_s, grace_s = settings.heartbeat_timeout_s, settings.check_overdue_grace_s
        return queries.fleet(db, now, now, timeout_s, grace_s)

    with database.read_sessions() as db:
        fast = median_ms(lambda: page_fleet(db), rounds)
        slow = median_ms(lambda: fleet_naive(db), rounds)
        assert [r.drift_mm for r in page_fleet(db)] == [r.drift_mm for r in fleet_naive(db)]
    out.append(("fleet data, one statement of per-robot LIMITs (the page's)", fast, ""))
    out.append(("fleet data, per-cell queries (baseline)", slow, f"{slow / fast:.1f}x slower"))
    with TestClient(create_app(settings, database)) as client:
        login = {"username": "bench", "password": "bench-password"}
        r = client.post("/api/v1/auth/login", json=login)
        assert r.status_code == 200

        def get(path: str) -> Callable[[], object]:
            def call() -> object:
                resp = client.get(path)
                assert resp.status_code == 200, (path, resp.status_code)
                return resp

            return call

        floor = median_ms(get("/static/app.css"), rounds)
        out.append(("static file through the app (floor)", floor, "1.0x"))
        for name, path in (
            ("fleet page `/` (200 cells, sparklines)", "/"),
            ("robot page `/robots/{id}` (trend SVG, 50 checks)", f"/robots/{robot_id}"),
            ("`GET /api/v1/robots/{id}/trend` (365 checks)", f"/api/v1/robots/{robot_id}/trend"),
            ("`GET /api/v1/alarms?state=open`", "/api/v1/alarms?state=open"),
        ):
            ms = median_ms(get(path), rounds)
            out.append((name, ms, f"{ms / floor:.1f}x the floor"))
    database.engine.dispose()
    return out


def table(rows: list[tuple[str, float, str]]) -> str:
    lines = ["| what | median (ms) | ratio |", "|---|---:|---|"]
    lines += [f"| {name} | {ms:.1f} | {ratio} |" for name, ms, ratio in rows]
    return "\n".join(lines)


def write(text: str) -> None:
    doc = DOC.read_text()
    start = doc.find("## Dashboard")
    cut = doc.index(MARKER)
    if 0 <= start < cut:  # replace our earlier section
        end = doc.find("\n## ", start + 1)
        end = cut if end < 0 or end > cut else end + 1
        doc = doc[:start] + doc[end:]
        cut = doc.index(MARKER)
    DOC.write_text(doc[:cut] + text + "\n" + doc[cut:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--write", action="store_true", help="record in docs/benchmarks.md")
    parser.add_argument("--rounds", type=int, default=15)
    args = parser.parse_args()
    rows = run(args.rounds)
    text = (
        f"## Dashboard (bench/dashboard.py)\n\n"
        f"`.venv/bin/python bench/dashboard.py --write` ({dt.date.today()}): {N_CELLS} cells, "
        f"{DAYS} daily checks each ({N_CELLS * DAYS} check results), {N_ALARMS} open alarms, "
        "SQLite, in process through the ASGI app, median of "
        f"{args.rounds} requests.\n\n{table(rows)}\n"
    )
    print(text)
    if args.write:
        write(text)


if __name__ == "__main__":
    main()
