"""The demo plant's pages in chromium: `multical demo` (server and virtual cells on one
simulated clock) until the fast-drifting robot has more than a simulated day of checks, then
its robot page: a readable time axis (distinct day ticks), both series, the forecast; and the
screenshots of the demo's pages for docs/img (MULTICAL_UPDATE_SCREENSHOTS=1)."""

from __future__ import annotations

import datetime as dt
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from dashhelp import shot
from liveserver import free_port

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    # the screenshot run only (`make screenshots`): it waits for a simulated day of checks,
    # which took longer than its 600 s deadline on a loaded machine; not verified in CI yet
    pytest.mark.skipif(
        os.environ.get("MULTICAL_UPDATE_SCREENSHOTS") != "1",
        reason="runs with `make screenshots` (MULTICAL_UPDATE_SCREENSHOTS=1)",
    ),
]
PASSWORD = "demo-password-1"


def _wait(predicate: Any, timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(1.0)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_the_demo_robot_page_shows_days_of_checks(browser: Any, tmp_path: Path) -> None:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log = (tmp_path / "demo.err").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "multical.cli", "demo", "--auto-operator", "--port", str(port),
         "--password", PASSWORD, "--data-dir", str(tmp_path / "demo")],
        stdout=subprocess.DEVNULL, stderr=log,
    )  # fmt: skip
    context = None
    try:
        op = httpx.Client(base_url=url, timeout=30)
        _wait(lambda: _up(op), 300, "the demo's server")
        op.post("/api/v1/auth/login", json={"username": "demo", "password": PASSWORD})

        def fast_robot() -> dict[str, Any] | None:
            robots = op.get("/api/v1/robots").json()["items"]
            return next((r for r in robots if r["name"] == "fast-drift-tx90"), None)

        robot = _wait(fast_robot, 120, "the fast-drift robot")

        def day_of_checks() -> bool:
            items = op.get(f"/api/v1/robots/{robot['id']}/checks", params={"limit": 500})
            times = [dt.datetime.fromisoformat(c["measured_at"]) for c in items.json()["items"]]
            return len(times) >= 6 and max(times) - min(times) > dt.timedelta(days=1)

        _wait(day_of_checks, 600, "a simulated day of checks")
        context = browser.new_context(viewport={"width": 1280, "height": 1000}, base_url=url)
        page = context.new_page()
        page.goto("/login?next=/")
        page.get_by_label("User name").fill("demo")
        page.get_by_label("Password").fill(PASSWORD)
        page.get_by_role("button", name="Log in").click()
        page.wait_for_url(lambda u: "/login" not in u)
        shot(page, "fleet")
        page.goto(f"/robots/{robot['id']}")
        chart = page.locator("svg.trend")
        ticks = chart.locator("text.tick").all_inner_texts()
        assert len(ticks) >= 2 and len(set(ticks)) == len(ticks), ticks  # no overprinting
        assert chart.locator("polyline.line").count() == 1
        assert chart.locator("polyline.line-device").count() == 1
        assert chart.locator("circle.pt title").count() >= 12  # exact values on hover
        assert "mm/day" in page.locator("#forecast").inner_text()
        page.locator("svg.trend").scroll_into_view_if_needed()
        shot(page, "robot")
        page.goto("/alarms?state=all")
        shot(page, "alarms-demo")
        page.goto("/jobs")
        shot(page, "jobs-demo")
    finally:
        if context is not None:
            context.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=120)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def _up(op: httpx.Client) -> bool:
    try:
        return (
            op.get("/healthz").status_code == 200
            and op.post(
                "/api/v1/auth/login", json={"username": "demo", "password": PASSWORD}
            ).is_success
        )
    except httpx.HTTPError:
        return False
