"""Honest states in a real chromium against a real ``multical serve`` whose plant clock the
test holds (a ``multical.clock/1`` file at scale 0, advanced by the test, never slept on):

- the mount interlock: no mount prompt while the robot reports busy, the page saying why it
  waits; the prompt once the cell is stopped and the robot idle;

Every cell is arranged through the public API, every gateway call goes through the real
gateway routes with the cell's own token."""

from __future__ import annotations

import datetime as dt
import re
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import httpx
import pytest
from dashhelp import ADMIN, FIXTURE_MM, PASSWORD, create_user, login, simulated
from liveserver import LiveServer, multical

from app.clock import SharedClock

pytestmark = pytest.mark.browser

START = dt.datetime(2026, 12, 24, 8, 0, tzinfo=dt.UTC)
DEADLINE_S = 600.0  # a state a loaded machine takes long to reach; only a hung test meets it


def _ok(r: httpx.Response) -> Any:
    assert r.status_code < 300, (r.request.method, r.request.url, r.status_code, r.text)
    return r.json() if r.content else None


@dataclass
class Plant:
    live: LiveServer
    clock: SharedClock
    token: str
    docs: tuple[dict[str, Any], dict[str, Any]]  # a simulated TX90 session and its result
    cells: dict[str, int] = field(default_factory=dict)
    robots: dict[str, int] = field(default_factory=dict)
    gateways: dict[str, str] = field(default_factory=dict)

    def op(self) -> httpx.Client:
        return httpx.Client(base_url=self.live.url, timeout=60.0,
                            headers={"Authorization": f"Bearer {self.token}"})  # fmt: skip

    def gateway(self, name: str) -> httpx.Client:
        return httpx.Client(base_url=self.live.url, timeout=60.0,
                            headers={"Authorization": f"Bearer {self.gateways[name]}"})  # fmt: skip

    def heartbeat(self, name: str, state: str, **extra: Any) -> dict[str, Any]:
        with self.gateway(name) as gw:
            return dict(_ok(gw.post("/api/v1/gateway/heartbeat", json={"state": state, **extra})))

    def cell(self, name: str, *, calibrated: bool) -> None:
        """A cell with a TX90, rod, fixture and gateway token; ``calibrated``: the simulated
        calibration uploaded and activated as its version 1."""
        with self.op() as c:
            cell = _ok(c.post("/api/v1/cells", json={"name": name}))
            robot = _ok(
                c.post("/api/v1/robots", json={"cell_id": cell["id"], "name": f"tx90-{name}"})
            )
            _ok(c.post("/api/v1/rods", json={"cell_id": cell["id"], "l1_mm": 125, "l2_mm": 500,
                                             "gamma_deg": 90}))  # fmt: skip
            _ok(c.post("/api/v1/fixtures", json={"cell_id": cell["id"], "positions_mm": FIXTURE_MM,
                                                 "home_position": 1}))  # fmt: skip
            token = _ok(c.post(f"/api/v1/cells/{cell['id']}/gateway-tokens", json={"name": "gw"}))
            self.cells[name], self.robots[name] = cell["id"], robot["id"]
            self.gateways[name] = token["token"]
            if calibrated:
                session, result = self.docs
                body = {"cell_id": cell["id"], "kind": "calibration", "session": session}
                ms = _ok(c.post("/api/v1/sessions", json=body))
                version = _ok(c.post(f"/api/v1/robots/{robot['id']}/parameter-versions",
                                     json={"result": result, "session_id": ms["id"]}))  # fmt: skip
                _ok(c.post(f"/api/v1/parameter-versions/{version['id']}/activate"))


@pytest.fixture(scope="module")
def plant(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Plant]:
    data_dir = tmp_path_factory.mktemp("honest")
    clock = SharedClock.create(data_dir / "clock.json", start=START, scale=0.0)
    live = LiveServer(f"sqlite:///{data_dir / 'multical.sqlite3'}", data_dir,
                      extra_env={"MULTICAL_CLOCK_FILE": str(clock.path)})  # fmt: skip
    try:
        create_user(live, ADMIN, PASSWORD, "admin")
        token = multical(live.env, "admin", "create-token", "--user", ADMIN).split()[-1]
        yield Plant(live, clock, token, simulated(data_dir, seed=3, per_position=8))
    finally:
        print(live.log.read_text()[-3000:])
        live.stop()


@pytest.fixture
def page(browser: Any, plant: Plant) -> Iterator[Any]:
    """A fresh, logged-out browser context at 1280x800 on this module's server."""
    context = browser.new_context(viewport={"width": 1280, "height": 800}, base_url=plant.live.url)
    context.set_default_timeout(120_000)  # only ends a hung test: the tests wait for states
    pg = context.new_page()
    pg.on("dialog", lambda d: d.accept())
    yield pg
    context.close()


def _wait(what: str, probe: Any) -> Any:
    """Poll ``probe`` until it returns something true (a state, not a duration)."""
    end = time.monotonic() + DEADLINE_S
    while time.monotonic() < end:
        value = probe()
        if value:
            return value
        time.sleep(0.3)  # a poll period; the loop waits on the state, with a deadline
    raise AssertionError(f"never reached: {what}")


def test_no_mount_prompt_while_the_robot_is_busy(page: Any, plant: Plant) -> None:
    plant.cell("mount", calibrated=True)
    rid = plant.robots["mount"]
    plant.heartbeat("mount", "busy")  # in production
    with plant.op() as c:
        recal = _ok(
            c.post("/api/v1/recalibrations", json={"robot_id": rid, "n_configurations": 10})
        )
        url = f"/api/v1/recalibrations/{recal['id']}"
        _wait("planned", lambda: _ok(c.get(url))["state"] == "awaiting_mount")
        try:
            login(page, next_path=f"/jobs/{recal['id']}")
            step = page.locator("#next-action").inner_text()
            assert step.startswith("Waiting for the cell to stop before the mount"), step
            assert "robot reports busy" in step and "next intermission" in step, step
            assert "Mount the device" not in step
            button = page.get_by_role("button", name=re.compile("Device mounted at position"))
            assert button.count() == 0
            # the cell stops: its robot reports idle, answered with the stop flag set
            assert plant.heartbeat("mount", "idle")["stop_flag"] is True
            page.reload()
            button.wait_for()
            position = _ok(c.get(url))["current_position"]
            step = page.locator("#next-action").inner_text()
            assert f"Mount the device at position {position}, then press Continue" in step, step
            button.click()
            _wait("measuring", lambda: _ok(c.get(url))["state"] == "measuring")
        finally:
            c.post(f"{url}/cancel", json={"reason": "test over"})
