"""Helpers for the service tests (imported by name: pytest puts this folder on sys.path)."""

from __future__ import annotations

from typing import Any

from appworld import World
from fastapi.testclient import TestClient


def make_job(client: TestClient, world: World, cell: str = "A", n: int = 3) -> dict[str, Any]:
    body = {
        "cell_id": world.cells[cell].id,
        "kind": "check",
        "targets": [{"joints_deg": [float(i), 10.0, 80.0, 0.0, 30.0, 0.0]} for i in range(n)],
    }
    r = client.post("/api/v1/jobs", json=body, headers=world.auth("operator"))
    assert r.status_code == 201, r.text
    return dict(r.json())


def readings_for(offer: dict[str, Any], shift_mm: float = 0.0) -> list[dict[str, Any]]:
    return [
        {
            "target_id": t["target_id"],
            "joints_deg": t["joints_deg"],
            "displacement_mm": [0.01 + shift_mm, -0.02, 0.005 * i],
            "measured_at": "2026-12-12T05:00:00Z",
        }
        for i, t in enumerate(offer["targets"])
    ]


def assert_problem(response: Any, status: int, field: str | None = None) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    body = dict(response.json())
    assert {"type", "title", "status", "detail", "field", "errors"} <= body.keys()
    assert body["status"] == status
    if field is not None:
        assert body["field"] == field, body
    return body
