"""A point-constraint session through a running ``multical serve`` and its real task queue:
uploaded over HTTP, solved by the queue's solve task (its cross-validation's steps recorded
on the row as it goes, the job page's live progress), the candidate awaiting approval. The
step-by-step view of that progress in the API and the page is test_constraint_gate's; here
the task's own callback is what records it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import create_engine, select

from app.models import Recalibration
from multical.identify.constraint_selection import SETTINGS
from tests.support.api import ok
from tests.support.constraints import simulated_document
from tests.support.dashboard import admin_token, sqlite_server
from tests.support.liveserver import LiveServer
from tests.support.waits import wait_until
from tests.support.world import FIXTURE_MM


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LiveServer, Path]]:
    folder = tmp_path_factory.mktemp("constraints-live")
    with sqlite_server(folder) as server:
        yield server, folder / "multical.sqlite3"


def test_the_queues_solve_task_records_its_steps_and_makes_the_candidate(
    live: tuple[LiveServer, Path],
) -> None:
    server, database = live
    token = admin_token(server)
    with httpx.Client(
        base_url=server.url, headers={"Authorization": f"Bearer {token}"}, timeout=120
    ) as c:
        cell = ok(c.post("/api/v1/cells", json={"name": "cell-constraints"}))["id"]
        robot = ok(c.post("/api/v1/robots", json={"cell_id": cell, "name": "tx90-sockets"}))["id"]
        ok(c.post("/api/v1/rods", json={"cell_id": cell, "l1_mm": 125, "l2_mm": 500,
                                        "gamma_deg": 90}))  # fmt: skip
        ok(c.post("/api/v1/fixtures", json={
            "cell_id": cell, "positions_mm": FIXTURE_MM, "home_position": 1,
            "base_origin_mm": [400.0, 0.0, 0.0], "base_yaw_deg": 0.0,
        }))  # fmt: skip
        up = ok(c.post(f"/api/v1/robots/{robot}/constraint-sessions", json=simulated_document()))

        def solved() -> dict[str, Any] | None:
            rec = ok(c.get(f"/api/v1/recalibrations/{up['id']}"))
            assert rec["state"] in ("solving", "awaiting_approval"), rec.get("reason")
            return dict(rec) if rec["state"] == "awaiting_approval" else None

        rec = wait_until(solved, f"recalibration {up['id']}'s candidate", timeout_s=600)
    assert rec["candidate_version_id"] is not None and rec["verdict"] is not None
    # done, the API shows no solve steps; the row keeps the last one the task recorded
    assert rec["progress"]["solve_steps_done"] is None
    engine = create_engine(f"sqlite:///{database}")
    try:
        with engine.connect() as conn:
            plan = conn.scalar(select(Recalibration.plan).where(Recalibration.id == up["id"]))
    finally:
        engine.dispose()
    total = len(SETTINGS) * 5  # 8 settings x 5 fold seeds
    assert plan is not None and plan["solve_steps"] == [total, total]
