"""Arrange a small fleet through the public API of a live server, and browser helpers.

Two cells: ``cell-1`` with a calibrated TX90 (a simulated calibration session uploaded,
calibrated here with the library, recorded and activated as version 1, plus a check-kind
session so the error map has check points) and ``cell-2`` with a TX90 never calibrated.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from liveserver import LiveServer, multical

CHROMIUM = "/usr/bin/chromium"
# the README's screenshots are rewritten only on request (MULTICAL_UPDATE_SCREENSHOTS=1), so a
# test run leaves the checkout clean; otherwise they go to a temporary folder
IMG_DIR = (
    Path(__file__).resolve().parents[2] / "docs" / "img"
    if os.environ.get("MULTICAL_UPDATE_SCREENSHOTS") == "1"
    else Path(tempfile.gettempdir()) / "multical-screenshots"
)
ADMIN, PASSWORD = "alice", "alice-password-1"
FIXTURE_MM = [
    [0.0, 0.0, 0.0],
    [164.796, -1.234, -0.295],
    [83.911, 191.802, -0.584],
    [2.836, 384.875, -0.434],
    [167.969, 384.015, -1.195],
]


@dataclass
class Fleet:
    url: str
    token: str
    cells: dict[str, int] = field(default_factory=dict)
    robots: dict[str, int] = field(default_factory=dict)
    sessions: dict[str, int] = field(default_factory=dict)
    n_readings: dict[str, int] = field(default_factory=dict)
    versions: dict[str, int] = field(default_factory=dict)

    def client(self) -> httpx.Client:
        return httpx.Client(
            base_url=self.url, headers={"Authorization": f"Bearer {self.token}"}, timeout=60.0
        )


def _ok(r: httpx.Response) -> Any:
    assert r.status_code < 300, (r.request.method, r.request.url, r.status_code, r.text)
    return r.json() if r.content else None


def simulated(tmp: Path, seed: int, per_position: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """A simulated TX90 session (multical.session/1) and its calibration (multical.result/1)."""
    s, r = tmp / f"s{seed}.json", tmp / f"r{seed}.json"
    cli = [sys.executable, "-m", "multical.cli"]
    subprocess.run(
        [*cli, "simulate", "-o", str(s), "--seed", str(seed), "--per-position", str(per_position)],
        check=True,
        capture_output=True,
    )
    subprocess.run([*cli, "calibrate", str(s), "-o", str(r)], check=True, capture_output=True)
    return json.loads(s.read_text()), json.loads(r.read_text())


def arrange(live: LiveServer) -> Fleet:
    multical(
        live.env,
        "admin",
        "create-user",
        ADMIN,
        "--role",
        "admin",
        "--password-stdin",
        stdin=PASSWORD + "\n",
    )
    token = multical(live.env, "admin", "create-token", "--user", ADMIN).split()[-1]
    fleet = Fleet(live.url, token)
    tmp = live.log.parent
    with fleet.client() as c:
        for name in ("cell-1", "cell-2"):
            cell = _ok(c.post("/api/v1/cells", json={"name": name}))
            robot = _ok(
                c.post("/api/v1/robots", json={"cell_id": cell["id"], "name": f"tx90-{name}"})
            )
            _ok(
                c.post(
                    "/api/v1/rods",
                    json={"cell_id": cell["id"], "l1_mm": 125, "l2_mm": 500, "gamma_deg": 90},
                )
            )
            _ok(
                c.post(
                    "/api/v1/fixtures",
                    json={"cell_id": cell["id"], "positions_mm": FIXTURE_MM, "home_position": 1},
                )
            )
            fleet.cells[name], fleet.robots[name] = cell["id"], robot["id"]
        session, result = simulated(tmp, seed=3, per_position=8)
        ms = _ok(
            c.post(
                "/api/v1/sessions",
                json={"cell_id": fleet.cells["cell-1"], "kind": "calibration", "session": session},
            )
        )
        fleet.sessions["calibration"], fleet.n_readings["calibration"] = (
            ms["id"],
            len(session["measurements"]),
        )
        version = _ok(
            c.post(
                f"/api/v1/robots/{fleet.robots['cell-1']}/parameter-versions",
                json={"result": result, "session_id": ms["id"]},
            )
        )
        _ok(c.post(f"/api/v1/parameter-versions/{version['id']}/activate"))
        fleet.versions["cell-1"] = version["id"]
        check_doc, _ = simulated(tmp, seed=3, per_position=2)  # the same robot
        ck = _ok(
            c.post(
                "/api/v1/sessions",
                json={"cell_id": fleet.cells["cell-1"], "kind": "check", "session": check_doc},
            )
        )
        fleet.sessions["check"], fleet.n_readings["check"] = (
            ck["id"],
            len(check_doc["measurements"]),
        )
    return fleet


def login(page: Any, username: str = ADMIN, password: str = PASSWORD, next_path: str = "/") -> None:
    page.goto(f"/login?next={next_path}")
    page.get_by_label("User name").fill(username)
    page.get_by_label("Password").fill(password)
    page.get_by_role("button", name="Log in").click()
    page.wait_for_url(lambda url: "/login" not in url)
    assert page.url.endswith(next_path), (page.url, next_path)


def shot(page: Any, name: str) -> Path:
    IMG_DIR.mkdir(parents=True, exist_ok=True)
    path = IMG_DIR / f"{name}.png"
    dismiss_viewer_notices(page)
    page.screenshot(path=str(path))
    return path


def dismiss_viewer_notices(page: Any) -> None:
    """Close the 3D view's notices before a picture: headless chromium renders WebGL in
    software, and viser says so in a toast that stays ("Software WebGL rendering detected"),
    covering part of the scene. What a person with a GPU does not see."""
    closed = 0
    for frame in page.frames:
        if "/viser/" not in frame.url:
            continue
        buttons = frame.locator(".mantine-Notification-root button")
        for i in range(buttons.count()):
            try:
                buttons.nth(i).click(timeout=2000)
                closed += 1
            except Exception:  # gone meanwhile (closed, or the view reconnected)
                pass
    if closed:
        page.wait_for_timeout(600)  # the toast's closing animation


def settle_viewer(page: Any, robot_id: int, timeout_s: float = 300.0) -> None:
    """Until the page's embedded 3D view of ``robot_id`` has drawn its scene (the viewer lists
    it with its nodes, GET /api/v1/viewer/scene, this browser's login), then a moment for the
    frames to render: for a picture of the page with its 3D view, not a synchronisation."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r = page.request.get("/api/v1/viewer/scene")
        views = r.json().get("clients", []) if r.ok else []
        if any(v["robot_id"] == robot_id and v["nodes"] for v in views):
            page.wait_for_timeout(1500)
            return
        page.wait_for_timeout(1000)
    raise AssertionError(f"the 3D view of robot {robot_id} drew nothing in {timeout_s} s")
