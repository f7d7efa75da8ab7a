"""Honest states in a real chromium against a real ``multical serve`` whose plant clock the
test holds (a ``multical.clock/1`` file at scale 0, advanced by the test, never slept on):

- the mount interlock: no mount prompt while the robot reports busy, the page saying why it
  waits; the prompt once the cell is stopped and the robot idle;
- a device alarm (a virtual cell's device knocked between two checks) cleared from its card
  with "Device re-seated: rebaseline", and not raised again by the checks after it;
- the fleet's states: a never-checked robot is "unchecked", not ok; a silent cell is stale
  with its heartbeat's age, its overdue check schedule flagged; a bridge's PLC link as it
  reports it; the OPC UA bridge against a real asyncua PLC: connected, PLC unreachable,
  service unreachable;

Every cell is arranged through the public API, every gateway call goes through the real
gateway routes with the cell's own token."""

from __future__ import annotations

import datetime as dt
import re
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
from dashhelp import ADMIN, FIXTURE_MM, PASSWORD, create_user, login, shot, simulated
from liveserver import LiveServer, multical
from playwright.sync_api import expect

from app.clock import SharedClock
from multical.cell import CellConfig, GatewayClient, VirtualCell

pytestmark = pytest.mark.browser
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "gateway"))  # opcuahelp

START = dt.datetime(2026, 12, 24, 8, 0, tzinfo=dt.UTC)
BUMP_MM = (0.45, -0.4, 0.2)  # |b| = 0.64 mm: the demo's knocked device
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


class Checks:
    """A virtual cell (the truth of the simulated calibration, seed 3) measuring the robot's
    checks when the test makes one due (``run-now``), stamped on the plant's clock."""

    def __init__(self, plant: Plant, name: str) -> None:
        self.plant, self.rid = plant, plant.robots[name]
        client = GatewayClient(plant.live.url, plant.gateways[name])
        self.vc = VirtualCell(CellConfig(seed=3, time_scale=1e6, bump_mm=BUMP_MM), client,
                              now=plant.clock.now)  # fmt: skip
        with plant.op() as c:  # the active version's check set is made by a task
            _wait(
                "a check set",
                lambda: _ok(c.get(f"/api/v1/robots/{self.rid}/monitoring"))["check_set"],
            )
            _ok(c.post("/api/v1/schedules", json={"robot_id": self.rid, "interval_s": 86400}))

    def run(self) -> dict[str, Any]:
        """One check, made due, measured by the cell, and evaluated by the service."""
        client = self.vc.client
        assert client is not None
        with self.plant.op() as c:
            before = _ok(c.get(f"/api/v1/robots/{self.rid}/checks"))["total"]
            _ok(c.post(f"/api/v1/robots/{self.rid}/checks/run-now"))
            client.heartbeat("idle")
            job = client.next_job()
            assert job is not None and job["kind"] == "check", job
            assert self.vc.run_job(job).state == "completed"
            page = _wait(
                "evaluated",
                lambda: (
                    (p := _ok(c.get(f"/api/v1/robots/{self.rid}/checks")))["total"] > before and p
                ),
            )
            return dict(page["items"][0])

    def knock(self) -> None:
        """The device moves by BUMP_MM from the cell's next reading on."""
        self.vc.physics.bump_at_s = self.vc.t_s


def test_a_device_alarm_cleared_by_rebaseline_from_its_card(page: Any, plant: Plant) -> None:
    plant.cell("knock", calibrated=True)
    checks = Checks(plant, "knock")
    assert checks.run()["is_baseline"]
    checks.knock()
    knocked = checks.run()
    assert knocked["device_offset_mm"] > 0.5, knocked
    with plant.op() as c:
        alarms = _ok(c.get("/api/v1/alarms", params={"robot_id": checks.rid}))["items"]
    (alarm,) = alarms
    assert alarm["kind"] == "device" and alarm["state"] == "raised", alarm
    login(page, next_path=f"/alarms?cell_id={plant.cells['knock']}")
    card = page.locator(f"#alarm-{alarm['id']}")
    assert "a recalibration does not answer this alarm" in card.inner_text()
    explained = card.locator(f"#rebaseline-{alarm['id']}").inner_text()
    assert "the next check the robot's new" in explained and "baseline" in explained
    card.get_by_role("button", name="Device re-seated: rebaseline").click()
    page.locator("#flash.ok").wait_for()
    assert "the next check becomes the new baseline" in page.locator("#flash").inner_text()
    with plant.op() as c:
        cleared = _ok(c.get(f"/api/v1/alarms/{alarm['id']}"))
    assert cleared["state"] == "cleared", cleared
    assert checks.run()["is_baseline"]  # the next check: the new baseline, where it is now
    after = checks.run()
    assert after["device_offset_mm"] < 0.01 and after["device_level"] == "ok", after
    with plant.op() as c:
        alarms = _ok(c.get("/api/v1/alarms", params={"robot_id": checks.rid}))["items"]
    assert [(a["id"], a["state"]) for a in alarms] == [(alarm["id"], "cleared")]
    page.goto(f"/alarms?cell_id={plant.cells['knock']}")
    assert page.locator("article.alarm-card").count() == 0  # none open
    page.goto("/alarms?state=all")  # the value when raised, the latest beside it
    value = page.locator(f"#alarm-{alarm['id']} p.value").inner_text()
    assert f"when raised: {alarm['raised_value_mm']:.3f} mm" in value, value
    assert "latest check" in value, value
    # the trend's tooltips in the zone the page shows times in, not UTC
    page.goto(f"/robots/{checks.rid}")
    page.evaluate("localStorage.setItem('multical.tz', 'Asia/Tokyo')")
    page.reload()
    tips = page.locator("svg circle.pt title").all_text_contents()
    assert tips and not any("UTC" in t for t in tips), tips
    assert all("GMT+9" in t for t in tips), tips


# -- the fleet's honest states (these advance the plant clock: they run last) ---------------


def _row(page: Any, name: str) -> Any:
    return page.locator(f'tr[data-cell="{name}"]')


def _status(page: Any, name: str) -> str:
    return str(_row(page, name).locator("td").nth(1).inner_text()).strip()


def test_a_never_checked_robot_is_not_shown_ok(page: Any, plant: Plant) -> None:
    plant.cell("fresh", calibrated=True)
    plant.heartbeat("fresh", "idle")
    login(page, next_path="/")
    assert _status(page, "fresh") == "unchecked"
    assert _row(page, "fresh").locator("td.last-check").inner_text().strip() == "never"
    page.goto(f"/robots/{plant.robots['fresh']}")
    assert page.locator("#robot-status-pill").inner_text().strip() == "unchecked"
    assert "never checked" in page.locator("p.summary").first.inner_text()


def test_a_silent_cell_is_shown_stale_with_its_age_and_its_overdue_check(
    page: Any, plant: Plant
) -> None:
    plant.cell("silent", calibrated=False)
    plant.cell("talking", calibrated=False)
    with plant.op() as c:
        _ok(c.post("/api/v1/schedules", json={"robot_id": plant.robots["silent"],
                                              "interval_s": 600}))  # fmt: skip
    plant.heartbeat("silent", "idle")  # its checks are never asked for: the schedule waits
    plant.clock.advance(2 * 3600)  # the silent cell says nothing for two plant hours
    plant.heartbeat("talking", "idle", plc_link="unreachable")
    login(page, next_path="/")
    silent = _row(page, "silent")
    assert _status(page, "silent") == "stale"
    assert "unknown" in silent.locator("td.robot-state").inner_text()
    link = silent.locator("td.link").inner_text()
    assert "service unreachable" in link and "heartbeat 2.0 h ago" in link, link
    overdue = silent.locator("td.last-check").inner_text()
    assert "overdue 2.0 h" in overdue, overdue  # due from its creation (no next time given)
    talking = _row(page, "talking")
    assert _status(page, "talking") == "unchecked"
    assert "PLC unreachable" in talking.locator("td.link").inner_text()
    assert "stale" in page.locator("p.summary").inner_text()
    shot(page, "fleet-stale")


def test_a_heartbeat_with_a_misspelt_plc_link_is_a_422_naming_it(plant: Plant) -> None:
    plant.cell("typo", calibrated=False)
    with plant.gateway("typo") as gw:
        r = gw.post("/api/v1/gateway/heartbeat", json={"state": "idle", "plc_link": "up"})
    assert r.status_code == 422, r.text
    assert "plc_link" in r.text


def test_the_opcua_cells_connection_state(page: Any, plant: Plant, tmp_path: Path) -> None:
    """The bridge (``multical gateway opcua``, a subprocess) against a real asyncua PLC
    simulator: connected; the PLC gone: PLC unreachable; the bridge gone: service
    unreachable once its heartbeat is older than the timeout."""
    from opcuahelp import Rig

    from multical.cell import CellConfig as PlcCell

    plant.cell("opc", calibrated=False)
    cell = PlcCell(seed=4, time_scale=50.0, production_s=0.0, target_s=1.0)
    rig = Rig(tmp_path, cell, plant.live.url, plant.gateways["opc"])
    try:
        rig.start_bridge()
        login(page, next_path="/")
        link = _row(page, "opc").locator("td.link")
        expect(link).to_contain_text("connected", timeout=DEADLINE_S * 1000)
        assert "unreachable" not in link.inner_text()
        rig.thread.stop()  # the PLC goes away; the bridge stays
        expect(link).to_contain_text("PLC unreachable", timeout=DEADLINE_S * 1000)
        assert _status(page, "opc") != "ok"
        rig.thread.start()
        expect(link).to_contain_text("connected", timeout=DEADLINE_S * 1000)
        assert rig.stop_bridge() == 0
        plant.clock.advance(600)  # ten plant minutes without a word from the bridge
        page.reload()
        expect(link).to_contain_text("service unreachable")
        assert _status(page, "opc") == "stale"
    finally:
        rig.close()


def test_the_alarms_page_cell_filter_names_the_cells_and_keeps_cell_id(
    page: Any, plant: Plant
) -> None:
    plant.cell("filtered", calibrated=False)
    cid = plant.cells["filtered"]
    login(page, next_path=f"/alarms?cell_id={cid}")
    options = [o.strip() for o in page.locator("#f-cell option").all_inner_texts()]
    assert all(options) and "filtered" in options, options
    assert page.locator("#f-cell").input_value() == str(cid)
    page.locator("#f-cell").select_option(label="all cells")
    page.get_by_role("button", name="Filter").click()
    page.wait_for_url(lambda url: f"cell_id={cid}" not in url)
    assert page.locator("#f-cell").input_value() == ""
