"""Honest states in a real chromium against a real ``multical serve`` whose plant clock the
test holds (a ``multical.clock/1`` file at scale 0, advanced by the test, never slept on) and
whose wall clock of liveness runs at real speed from a file too (``MULTICAL_WALL_CLOCK_FILE``),
which a test advances past the heartbeat timeout instead of waiting it out:

- the mount interlock: no mount prompt while the robot reports busy, the page saying why it
  waits; the prompt once the cell is stopped and the robot idle;
- a device alarm (a virtual cell's device knocked between two checks) cleared from its card
  with "Device re-seated: rebaseline", and not raised again by the checks after it;
- the fleet's states: a never-checked robot is "unchecked", not ok; a silent cell is stale
  ("service unreachable"); one behind the plant clock says so, with by how much, its overdue
  check schedule flagged; a bridge's PLC link as it
  reports it; the OPC UA bridge against a real asyncua PLC: connected, PLC unreachable,
  service unreachable;

Every cell is arranged through the public API, every gateway call goes through the real
gateway routes with the cell's own token."""

from __future__ import annotations

import datetime as dt
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

from app.clock import SharedClock
from app.settings import Settings
from multical.cell import CellConfig, GatewayClient, VirtualCell
from tests.support.api import ok
from tests.support.dashboard import (
    ADMIN,
    FIXTURE_MM,
    PASSWORD,
    create_user,
    login,
    shot,
    simulated,
    without_3d_view,
)
from tests.support.liveserver import LiveServer, multical
from tests.support.waits import wait_until

pytestmark = pytest.mark.browser

START = dt.datetime(2026, 12, 24, 8, 0, tzinfo=dt.UTC)
BUMP_MM = (0.45, -0.4, 0.2)  # |b| = 0.64 mm: the demo's knocked device
DEADLINE_S = 600.0  # a state a loaded machine takes long to reach; only a hung test meets it
HEARTBEAT_TIMEOUT_S = float(Settings.model_fields["heartbeat_timeout_s"].default)  # the server's


@dataclass
class Plant:
    live: LiveServer
    clock: SharedClock
    wall: SharedClock  # the server's wall clock (real speed; a test moves it past a timeout)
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
            return dict(ok(gw.post("/api/v1/gateway/heartbeat", json={"state": state, **extra})))

    def cell(self, name: str, *, calibrated: bool) -> None:
        """A cell with a TX90, rod, fixture and gateway token; ``calibrated``: the simulated
        calibration uploaded and activated as its version 1."""
        with self.op() as c:
            cell = ok(c.post("/api/v1/cells", json={"name": name}))
            robot = ok(
                c.post("/api/v1/robots", json={"cell_id": cell["id"], "name": f"tx90-{name}"})
            )
            ok(c.post("/api/v1/rods", json={"cell_id": cell["id"], "l1_mm": 125, "l2_mm": 500,
                                             "gamma_deg": 90}))  # fmt: skip
            ok(c.post("/api/v1/fixtures", json={"cell_id": cell["id"], "positions_mm": FIXTURE_MM,
                                                 "home_position": 1}))  # fmt: skip
            token = ok(c.post(f"/api/v1/cells/{cell['id']}/gateway-tokens", json={"name": "gw"}))
            self.cells[name], self.robots[name] = cell["id"], robot["id"]
            self.gateways[name] = token["token"]
            if calibrated:
                session, result = self.docs
                body = {"cell_id": cell["id"], "kind": "calibration", "session": session}
                ms = ok(c.post("/api/v1/sessions", json=body))
                version = ok(c.post(f"/api/v1/robots/{robot['id']}/parameter-versions",
                                     json={"result": result, "session_id": ms["id"]}))  # fmt: skip
                ok(c.post(f"/api/v1/parameter-versions/{version['id']}/activate"))


@pytest.fixture(scope="module")
def plant(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Plant]:
    data_dir = tmp_path_factory.mktemp("honest")
    clock = SharedClock.create(data_dir / "clock.json", start=START, scale=0.0)
    wall = SharedClock.create(data_dir / "wall.json", scale=1.0)
    live = LiveServer(f"sqlite:///{data_dir / 'multical.sqlite3'}", data_dir,
                      extra_env={"MULTICAL_CLOCK_FILE": str(clock.path),
                                 "MULTICAL_WALL_CLOCK_FILE": str(wall.path)})  # fmt: skip
    try:
        create_user(live, ADMIN, PASSWORD, "admin")
        token = multical(live.env, "admin", "create-token", "--user", ADMIN).split()[-1]
        yield Plant(live, clock, wall, token, simulated(data_dir, seed=3, per_position=8))
    finally:
        print(live.log.read_text()[-3000:])
        live.stop()


@pytest.fixture
def page(browser: Any, plant: Plant) -> Iterator[Any]:
    """A fresh, logged-out browser context at 1280x800 on this module's server, without the
    pages' 3D views (none of these tests looks at one)."""
    context = browser.new_context(viewport={"width": 1280, "height": 800}, base_url=plant.live.url)
    context.set_default_timeout(120_000)  # only ends a hung test: the tests wait for states
    pg = context.new_page()
    without_3d_view(pg)
    pg.on("dialog", lambda d: d.accept())
    yield pg
    context.close()


def test_no_mount_prompt_while_the_robot_is_busy(page: Any, plant: Plant) -> None:
    plant.cell("mount", calibrated=True)
    rid = plant.robots["mount"]
    plant.heartbeat("mount", "busy")  # in production
    with plant.op() as c:
        recal = ok(c.post("/api/v1/recalibrations", json={"robot_id": rid, "n_configurations": 10}))
        url = f"/api/v1/recalibrations/{recal['id']}"
        wait_until(
            lambda: ok(c.get(url))["state"] == "awaiting_mount",
            "planned",
            timeout_s=DEADLINE_S,
            every_s=0.3,
        )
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
            position = ok(c.get(url))["current_position"]
            step = page.locator("#next-action").inner_text()
            assert f"Mount the device at position {position}, then press Continue" in step, step
            button.click()
            wait_until(
                lambda: ok(c.get(url))["state"] == "measuring",
                "measuring",
                timeout_s=DEADLINE_S,
                every_s=0.3,
            )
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
            wait_until(
                lambda: ok(c.get(f"/api/v1/robots/{self.rid}/monitoring"))["check_set"],
                "a check set",
                timeout_s=DEADLINE_S,
                every_s=0.3,
            )
            ok(c.post("/api/v1/schedules", json={"robot_id": self.rid, "interval_s": 86400}))

    def run(self) -> dict[str, Any]:
        """One check, made due, measured by the cell, and evaluated by the service."""
        client = self.vc.client
        assert client is not None
        with self.plant.op() as c:
            before = ok(c.get(f"/api/v1/robots/{self.rid}/checks"))["total"]
            ok(c.post(f"/api/v1/robots/{self.rid}/checks/run-now"))
            client.heartbeat("idle")
            job = client.next_job()
            assert job is not None and job["kind"] == "check", job
            assert self.vc.run_job(job).state == "completed"
            page = wait_until(
                lambda: (
                    (p := ok(c.get(f"/api/v1/robots/{self.rid}/checks")))["total"] > before and p
                ),
                "evaluated",
                timeout_s=DEADLINE_S,
                every_s=0.3,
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
        alarms = ok(c.get("/api/v1/alarms", params={"robot_id": checks.rid}))["items"]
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
        cleared = ok(c.get(f"/api/v1/alarms/{alarm['id']}"))
    assert cleared["state"] == "cleared", cleared
    assert checks.run()["is_baseline"]  # the next check: the new baseline, where it is now
    after = checks.run()
    assert after["device_offset_mm"] < 0.01 and after["device_level"] == "ok", after
    with plant.op() as c:
        alarms = ok(c.get("/api/v1/alarms", params={"robot_id": checks.rid}))["items"]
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


def test_the_step_timer_counts_on_across_a_write_during_validation(page: Any, plant: Plant) -> None:
    """The job page's "working for" counts from the time the recalibration entered its state,
    by the service's clock: a write of the job's row that is no state change (its updated_at
    moves, as with any write; made here in the database, the job page then refreshes in
    place) does not restart it. A rollback of v1 stays validating: no gateway runs its check."""
    plant.cell("timer", calibrated=True)
    rid = plant.robots["timer"]
    session, result = plant.docs
    with plant.op() as c:  # v2 supersedes v1
        body = {"cell_id": plant.cells["timer"], "kind": "calibration", "session": session}
        ms = ok(c.post("/api/v1/sessions", json=body))
        v2 = ok(c.post(f"/api/v1/robots/{rid}/parameter-versions",
                        json={"result": result, "session_id": ms["id"]}))  # fmt: skip
        ok(c.post(f"/api/v1/parameter-versions/{v2['id']}/activate"))
        v1 = next(v for v in ok(c.get(f"/api/v1/robots/{rid}/parameter-versions"))["items"]
                  if v["version"] == 1)  # fmt: skip
        recal = ok(c.post(f"/api/v1/parameter-versions/{v1['id']}/rollback"))
        url = f"/api/v1/recalibrations/{recal['id']}"
        try:
            assert recal["state"] == "validating" and recal["busy_for_s"] == 0.0, recal
            login(page, next_path=f"/jobs/{recal['id']}")
            elapsed = page.locator("#job-elapsed")
            assert elapsed.get_attribute("data-elapsed-s") == "0"
            plant.clock.advance(300)  # five plant minutes into the validation
            page.reload()
            assert elapsed.get_attribute("data-elapsed-s") == "300"
            # the page counts on at the plant clock's rate: this one stands still until the
            # test advances it, so the page's count stays the server's
            assert elapsed.get_attribute("data-clock-rate") == str(plant.clock.scale)
            assert _working_s(elapsed.inner_text()) == 300
            plant.clock.advance(120)
            written = _touch(plant, recal["id"])
            assert ok(c.get(url))["updated_at"] != recal["updated_at"]
            # the page's poll sees the new updated_at and swaps the fresh #job in
            page.wait_for_selector(f"#job[data-updated='{written.isoformat()}']")
            assert page.locator("#job").get_attribute("data-state") == "validating"
            assert elapsed.get_attribute("data-elapsed-s") == "420"
            assert _working_s(elapsed.inner_text()) == 420, elapsed.inner_text()
            out = ok(c.get(url))
            assert out["busy_since"] == recal["busy_since"] and out["busy_for_s"] == 420.0
        finally:
            c.post(f"{url}/cancel", json={"reason": "test over"})


def _working_s(shown: str) -> int:
    """The seconds "· working for 7 min 3 s (since ...)" says."""
    m = re.match(r"· working for (?:(\d+) min )?(\d+) s", shown)
    assert m is not None, shown
    return int(m[1] or 0) * 60 + int(m[2])


def _touch(plant: Plant, recal_id: int) -> dt.datetime:
    """A write of the recalibration's row that is no state change, at the plant's now: its
    updated_at moves (what the models' onupdate does to any write of it)."""
    from sqlalchemy import create_engine, text

    now = plant.clock.now()
    engine = create_engine(plant.live.env["MULTICAL_DATABASE_URL"])
    try:
        with engine.begin() as conn:
            conn.execute(
                text("UPDATE recalibrations SET updated_at = :t WHERE id = :id"),
                {"t": now.replace(tzinfo=None), "id": recal_id},  # SQLite: naive UTC
            )
    finally:
        engine.dispose()
    return now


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


def test_a_silent_cell_is_shown_stale_and_one_behind_the_plant_clock_as_behind(
    page: Any, plant: Plant
) -> None:
    """A cell never heard is silent (stale, "service unreachable"); one heard seconds ago by
    the wall clock whose heartbeat is two hours old on the plant's (the simulation ran ahead
    of it) is "behind the plant clock", its robot state known, its overdue check flagged."""
    plant.cell("silent", calibrated=False)
    plant.cell("slow", calibrated=False)
    plant.cell("talking", calibrated=False)
    with plant.op() as c:
        ok(c.post("/api/v1/schedules", json={"robot_id": plant.robots["slow"],
                                              "interval_s": 600}))  # fmt: skip
    plant.heartbeat("slow", "idle")  # its checks are never asked for: the schedule waits
    plant.clock.advance(2 * 3600)  # the plant runs two hours ahead of the slow cell
    plant.heartbeat("talking", "idle", plc_link="unreachable")
    login(page, next_path="/")
    silent = _row(page, "silent")
    assert _status(page, "silent") == "stale"
    assert "unknown" in silent.locator("td.robot-state").inner_text()
    link = silent.locator("td.link").inner_text()
    assert "service unreachable" in link and "never heard" in link, link
    slow = _row(page, "slow")
    assert _status(page, "slow") == "behind"
    assert slow.locator("td.robot-state").inner_text().strip() == "idle"
    link = slow.locator("td.link").inner_text()
    assert "behind the plant clock by 2.0 h" in link, link
    assert "service unreachable" not in link and "heartbeat" in link, link
    overdue = slow.locator("td.last-check").inner_text()
    assert "overdue 2.0 h" in overdue, overdue  # due from its creation (no next time given)
    talking = _row(page, "talking")
    assert _status(page, "talking") == "unchecked"
    assert "PLC unreachable" in talking.locator("td.link").inner_text()
    summary = page.locator("p.summary").inner_text()
    assert "stale" in summary and "behind" in summary, summary
    page.goto(f"/robots/{plant.robots['slow']}")
    line = page.locator("p.summary").first.inner_text()
    assert "behind the plant clock by 2.0 h" in line and "unknown" not in line, line
    page.goto("/")
    shot(page, "fleet-stale")


def test_a_heartbeat_with_a_misspelt_plc_link_is_a_422_naming_it(plant: Plant) -> None:
    plant.cell("typo", calibrated=False)
    with plant.gateway("typo") as gw:
        r = gw.post("/api/v1/gateway/heartbeat", json={"state": "idle", "plc_link": "up"})
    assert r.status_code == 422, r.text
    assert "plc_link" in r.text


def test_the_opcua_cells_connection_state(page: Any, plant: Plant, tmp_path: Path) -> None:
    """The bridge (``multical gateway opcua``, a subprocess) against a real asyncua PLC
    simulator: connected; the PLC gone: PLC unreachable; the bridge gone: behind the plant
    clock as the plant runs on, service unreachable once its heartbeat is older than the
    timeout by the wall clock."""
    from multical.cell import CellConfig as PlcCell
    from tests.support.opcua import Rig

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
        page.reload()  # heard seconds ago by the wall clock: behind the plant, not unreachable
        expect(link).to_contain_text("behind the plant clock by 10 min")
        assert _status(page, "opc") == "behind"

        # silent by the wall clock once the heartbeat timeout has passed (the gateway's
        # liveness is on the wall clock: the server's, moved past the timeout); the page
        # reloaded until it says so
        plant.wall.advance(HEARTBEAT_TIMEOUT_S + 1)

        def stale() -> bool:
            page.reload()
            return _status(page, "opc") == "stale"

        wait_until(stale, "the bridge's cell shown stale", timeout_s=DEADLINE_S, every_s=1.0)
        assert "service unreachable" in link.inner_text()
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
