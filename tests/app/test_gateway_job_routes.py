"""The gateway's job routes after their statement cuts (issue 20 item 1, docs/benchmarks.md
"fourth step"): what each answers is what it answered before, on both backends."""

from __future__ import annotations

from typing import Any

from apphelp import make_job, readings_for
from appworld import World
from fastapi.testclient import TestClient
from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from app.models import IngestBatch, Job, Reading

NEXT_JOB = "/api/v1/gateway/next-job"


def _pending_job_not_numbered_as_its_cell(client: TestClient, world: World, cell: str) -> int:
    """A pending job of ``cell`` whose id is not the cell's (and no other such)."""
    job = make_job(client, world, cell=cell)
    if job["id"] == world.cells[cell].id:
        op = world.auth("operator")
        assert client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=op).is_success
        job = make_job(client, world, cell=cell)
    return int(job["id"])


def test_heartbeat_says_whether_its_own_cell_has_work(client: TestClient, world: World) -> None:
    """The status row's pending-work EXISTS names the cell by its parameter: on SQLite the
    heartbeat's UPDATE ... RETURNING rendered the correlated ``jobs.cell_id = cells.id``
    unqualified (``cell_id = id``), which inside the subquery is the job's own id."""
    _pending_job_not_numbered_as_its_cell(client, world, "B")
    for cell, pending in (("A", False), ("B", True)):
        gw = world.auth(cell)
        r = client.post("/api/v1/gateway/heartbeat", json={"state": "idle"}, headers=gw)
        assert r.status_code == 200, r.text
        assert r.json()["job_pending"] is pending, (cell, r.json())
        assert client.get("/api/v1/gateway/status", headers=gw).json()["job_pending"] is pending
