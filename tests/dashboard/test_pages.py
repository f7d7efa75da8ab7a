"""The dashboard in a real chromium against a real server: login, every page rendered (with a
screenshot for the README), usable at tablet width, and alarm acknowledgement via the API."""

from __future__ import annotations

import datetime as dt
from typing import Any
from zoneinfo import ZoneInfo

import httpx
import pytest
from sqlalchemy import create_engine, text

from tests.support.dashboard import ADMIN, Fleet, login, shot, without_3d_view
from tests.support.liveserver import LiveServer

pytestmark = pytest.mark.browser


def test_unauthenticated_browser_is_sent_to_login(page: Any, fleet: Fleet) -> None:
    for path in ("/", f"/robots/{fleet.robots['cell-1']}", "/alarms", "/jobs", "/admin/users"):
        page.goto(path)
        assert "/login" in page.url, path
        assert page.get_by_label("User name").is_visible()
    # a wrong password is refused, with the API's message shown
    page.get_by_label("User name").fill(ADMIN)
    page.get_by_label("Password").fill("wrong-password")
    page.get_by_role("button", name="Log in").click()
    page.locator("#flash.error").wait_for()
    assert page.locator("#flash").inner_text() == "wrong username or password"  # no field name
    assert "/login" in page.url


def test_login_then_fleet_shows_every_cell(page: Any, fleet: Fleet) -> None:
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    login(page, next_path="/")
    rows = page.locator("table.fleet tbody tr")
    assert rows.count() == len(fleet.cells)
    assert page.locator("tr[data-cell='cell-1'] a").inner_text() == "cell-1"
    assert "never" in page.locator("tr[data-cell='cell-2']").inner_text()  # no check yet
    shot(page, "fleet-two-cells")  # the demo's fleet is fleet.png (test_demo_pages)
    assert page.request.get("/favicon.ico").status == 200
    page.goto("/admin/users")  # its username pattern compiles (Chromium's v-mode)
    page.get_by_label("User name").fill("bad name!")
    assert page.evaluate("document.querySelector('#new-username').validity.patternMismatch")
    assert errors == []


PAGES = {
    "robot": "/robots/{robot}",
    "sessions": "/sessions",
    "session": "/sessions/{session}",
    "jobs": "/jobs",
    "alarms": "/alarms?state=all",
    "users": "/admin/users",
    "tokens": "/admin/tokens",
    "api-tokens": "/tokens",
    "plant": "/admin/plant",
}


@pytest.mark.parametrize("name", sorted(PAGES))
def test_page_renders_and_fits_a_tablet(page: Any, fleet: Fleet, name: str) -> None:
    path = PAGES[name].format(robot=fleet.robots["cell-1"], session=fleet.sessions["calibration"])
    login(page, next_path=path)
    assert page.locator("h1").count() == 1
    assert "Not found" not in page.locator("h1").inner_text()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.reload()
    if name != "robot":  # the robot page's 3D iframe keeps loading; the others settle
        page.wait_for_load_state("networkidle")
    shot(page, {"robot": "robot-no-checks", "alarms": "alarms-list"}.get(name, name))
    page.set_viewport_size({"width": 768, "height": 1024})
    overflow = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
    assert overflow <= 0, f"{name} is {overflow} px wider than a 768 px tablet"
    unlabelled = page.evaluate(
        """[...document.querySelectorAll('input:not([type=hidden]), select')]
             .filter(e => !e.labels || e.labels.length === 0).map(e => e.name)"""
    )
    assert unlabelled == []
    assert errors == []


def test_session_page_lists_its_readings_and_links_the_export(page: Any, fleet: Fleet) -> None:
    sid = fleet.sessions["calibration"]
    login(page, next_path=f"/sessions/{sid}")
    assert page.locator("table.readings tbody tr").count() == fleet.n_readings["calibration"]
    link = page.get_by_role("link", name="Download (multical.session/1)")
    with page.expect_download() as dl:
        link.click()
    doc = dl.value.path().read_text()
    assert '"format": "multical.session/1"' in doc or '"format":"multical.session/1"' in doc


def _raise_alarm(live: LiveServer, fleet: Fleet) -> int:
    """Arrange: an open alarm row in the server's SQLite file (alarms are raised by check
    evaluation, which needs days of checks; the acknowledging is what is under test)."""
    engine = create_engine(live.env["MULTICAL_DATABASE_URL"])
    with engine.begin() as conn:
        conn.execute(
            text(
                "INSERT INTO alarms (cell_id, robot_id, kind, level, state, message, value_mm,"
                " sets_stop_flag, raised_at) VALUES (:c, :r, 'robot', 'alarm', 'raised',"
                " 'robot drift above the alarm level', 0.62, 1, CURRENT_TIMESTAMP)"
            ),
            {"c": fleet.cells["cell-1"], "r": fleet.robots["cell-1"]},
        )
        alarm_id = int(conn.execute(text("SELECT max(id) FROM alarms")).scalar_one())
    engine.dispose()
    return alarm_id


def test_acknowledge_an_alarm_with_a_comment(page: Any, live: LiveServer, fleet: Fleet) -> None:
    alarm_id = _raise_alarm(live, fleet)
    login(page, next_path="/alarms")
    card = page.locator(f"#alarm-{alarm_id}")
    assert card.locator(".state").inner_text() == "raised"
    # the badge is filled by the page's poll (app.js): wait for it, not for the machine
    page.wait_for_function(
        "() => document.querySelector('#alarm-count').innerText.trim() !== ''", timeout=300_000
    )
    shot(page, "alarms")
    assert "robot drift when raised: 0.620 mm, alarm level" in card.locator(".value").inner_text()
    assert card.locator("input").count() == 1  # one comment box
    card.locator(f"#note-{alarm_id}").fill("checked the rod, recalibrating")
    card.get_by_role("button", name="Acknowledge").click()
    page.wait_for_selector(f"#alarm-{alarm_id}[data-state='acknowledged']")  # in place
    assert page.locator("#flash.ok").inner_text() == f"Alarm {alarm_id} acknowledged."
    with fleet.client() as c:
        alarm = c.get(f"/api/v1/alarms/{alarm_id}").json()
    assert alarm["state"] == "acknowledged"
    assert alarm["acknowledged_by"] == ADMIN
    assert [x["text"] for x in alarm["comments"]] == ["checked the rod, recalibrating"]


def test_a_write_without_the_csrf_header_is_refused(page: Any, fleet: Fleet) -> None:
    """The dashboard's writes work only because they carry the CSRF token: the same call
    from the logged-in page without it is refused by the API."""
    login(page)
    status = page.evaluate(
        """async (rid) => (await fetch(`/api/v1/robots/${rid}`, {method: 'PATCH',
             headers: {'Content-Type': 'application/json'},
             body: JSON.stringify({warning_level_mm: 0.31})})).status""",
        fleet.robots["cell-2"],
    )
    assert status == 403


def test_thresholds_are_edited_through_the_api(page: Any, fleet: Fleet) -> None:
    rid = fleet.robots["cell-2"]
    without_3d_view(page)  # the form is under test, not the view
    login(page, next_path=f"/robots/{rid}")
    page.get_by_label("Warning level (mm)").fill("0.25")
    page.get_by_label("Alarm level (mm)").fill("0.45")
    page.get_by_label("Why (recorded in the audit log)").fill("the customer's new tolerance")
    # wait for the save's answer and the reload it triggers (data-reload), not for the field
    # the test itself just filled in
    saved = f"/api/v1/robots/{rid}"
    with (
        page.expect_response(lambda r: r.request.method == "PATCH" and r.url.endswith(saved)) as r,
        page.expect_navigation(),
    ):
        page.get_by_role("button", name="Save thresholds").click()
    assert r.value.ok, r.value.status
    assert page.get_by_label("Warning level (mm)").input_value() == "0.25"  # as reloaded
    with fleet.client() as c:
        robot = c.get(f"/api/v1/robots/{rid}").json()
    assert (robot["warning_level_mm"], robot["alarm_level_mm"]) == (0.25, 0.45)
    said = page.locator("#levels-changed-by").inner_text()
    assert f"Last set by {ADMIN}" in said and "warning 0.300 → 0.250 mm" in said


def test_clearing_a_condition_still_present_needs_a_reason(
    page: Any, live: LiveServer, fleet: Fleet
) -> None:
    alarm_id = _raise_alarm(live, fleet)
    login(page, next_path="/alarms")
    card = page.locator(f"#alarm-{alarm_id}")
    assert "still present" in card.inner_text()
    card.get_by_role("button", name="Clear").click()
    assert "Give a reason to clear" in page.locator("#flash.error").inner_text()
    with fleet.client() as c:
        assert c.get(f"/api/v1/alarms/{alarm_id}").json()["state"] == "raised"
    dialogs: list[str] = []
    page.on("dialog", lambda d: dialogs.append(d.message))
    card.locator(f"#note-{alarm_id}").fill("device re-seated, checking next cycle")
    card.get_by_role("button", name="Clear").click()
    page.locator("#flash.ok").wait_for()
    assert dialogs and "still present" in dialogs[0] and "0.620 mm" in dialogs[0]
    with fleet.client() as c:
        alarm = c.get(f"/api/v1/alarms/{alarm_id}").json()
    assert alarm["state"] == "cleared"
    assert [x["text"] for x in alarm["comments"]] == ["device re-seated, checking next cycle"]
    # the cleared card tells what was true when it was cleared, not "still present" now
    page.goto(f"/alarms?state=all#alarm-{alarm_id}")
    condition = page.locator(f"#alarm-{alarm_id} .condition").inner_text()
    assert "still present at its last check when it was cleared" in condition, condition


def test_a_fleet_row_changes_state_without_a_reload(page: Any, fleet: Fleet) -> None:
    with fleet.client() as c:
        secret = c.post(
            f"/api/v1/cells/{fleet.cells['cell-2']}/gateway-tokens", json={"name": "live-test"}
        ).json()["token"]
    login(page, next_path="/")
    row = page.locator("tr[data-cell='cell-2']")
    assert "busy" not in row.inner_text()
    page.evaluate("window.__no_reload = 1")
    r = httpx.post(f"{fleet.url}/api/v1/gateway/heartbeat", json={"state": "busy"},
                   headers={"Authorization": f"Bearer {secret}"}, timeout=30)  # fmt: skip
    assert r.status_code == 200, r.text
    page.wait_for_function(
        # a function, not an expression: an expression is eval()ed in the page, which the CSP
        # forbids
        "() => document.querySelector(\"tr[data-cell='cell-2']\").innerText.includes('busy')",
        timeout=30_000,
    )
    assert page.evaluate("window.__no_reload") == 1  # the same document: updated in place


def test_times_render_in_the_browsers_zone(browser: Any, live: LiveServer, fleet: Fleet) -> None:
    context = browser.new_context(base_url=live.url, timezone_id="Europe/Berlin")
    page = context.new_page()
    try:
        login(page, next_path="/sessions")
        t = page.locator("table.sessions time").first
        iso_utc = dt.datetime.fromisoformat(t.get_attribute("datetime"))
        berlin = iso_utc.astimezone(ZoneInfo("Europe/Berlin"))
        assert t.inner_text() == berlin.strftime("%Y-%m-%d %H:%M:%S %Z")
        assert t.get_attribute("title") == berlin.isoformat() + " (Europe/Berlin)"
        # a user may pin another zone: UTC, kept across pages
        page.get_by_label("Time zone").select_option("UTC")
        assert t.inner_text() == iso_utc.strftime("%Y-%m-%d %H:%M:%S UTC")
        page.goto("/sessions")
        assert page.locator("table.sessions time").first.inner_text().endswith(" UTC")
    finally:
        context.close()


def test_sessions_beyond_200_are_reached_by_paging(page: Any, fleet: Fleet) -> None:
    with fleet.client() as c:
        cell = c.post("/api/v1/cells", json={"name": "paging"}).json()
        c.post("/api/v1/robots", json={"cell_id": cell["id"], "name": "tx90-paging"})
        doc = c.get(f"/api/v1/sessions/{fleet.sessions['check']}/export").json()
        doc["measurements"] = doc["measurements"][:10]
        ids = [
            c.post("/api/v1/sessions",
                   json={"cell_id": cell["id"], "kind": "check", "session": doc}).json()["id"]
            for _ in range(230)
        ]  # fmt: skip
    login(page, next_path=f"/sessions?cell_id={cell['id']}")
    assert "Sessions 1-50 of 230" in page.locator(".pager").first.inner_text()
    for _ in range(4):
        page.locator(".pager").first.get_by_role("link", name="older").click()
        page.wait_for_load_state("load")
    assert "Sessions 201-230 of 230" in page.locator(".pager").first.inner_text()
    shown = page.locator("table.sessions tbody tr td:first-child a").all_inner_texts()
    assert shown[-1] == f"Session {ids[0]}" and len(shown) == 30  # the oldest, past row 200


def test_the_robot_page_says_who_approved_each_version(page: Any, fleet: Fleet) -> None:
    login(page, next_path=f"/robots/{fleet.robots['cell-1']}")
    row = page.locator("section.card", has_text="Parameter versions").locator("tbody tr").first
    assert f"by {ADMIN}" in row.inner_text()


def test_an_admin_manages_the_plant_over_the_api(page: Any, fleet: Fleet) -> None:
    login(page, next_path="/admin/plant")

    def card() -> Any:
        return page.locator("section[data-cell='cell-admin']")

    def submit(button: Any) -> None:  # each form reloads the page once the API has answered
        with page.expect_navigation():
            button.click()

    page.get_by_label("Cell name").fill("cell-admin")
    submit(page.get_by_role("button", name="Create cell"))
    card().get_by_label("Robot name").fill("tx90-admin")
    submit(card().get_by_role("button", name="Add robot"))
    card().get_by_label("Warning level (mm)").fill("0.2")
    card().get_by_label("Alarm level (mm)").fill("0.4")
    card().get_by_label("Why (audited)").fill("the cell's tolerance")
    submit(card().get_by_role("button", name="Save robot"))
    card().get_by_label("l2 (mm)").fill("350")
    submit(card().get_by_role("button", name="Add rod"))
    # a cell without a fixture gets an empty form (nothing of another cell's prefilled)
    positions = card().get_by_label("Positions in W (mm): five [x, y, z] rows, JSON")
    assert positions.input_value() == ""
    positions.fill("[[0, 0, 0], [164.796, -1.234, -0.295], [82.1, 142.3, 0], "
                   "[-82.4, 142.0, 0], [-164.9, 0, 0]]")  # fmt: skip
    submit(card().get_by_role("button", name="Add fixture"))
    assert card().get_by_role("button", name="Replace fixture").is_visible()
    with fleet.client() as c:
        cell = next(x for x in c.get("/api/v1/cells").json()["items"] if x["name"] == "cell-admin")
        robot = next(x for x in c.get("/api/v1/robots").json()["items"]
                     if x["cell_id"] == cell["id"])  # fmt: skip
        rods = c.get("/api/v1/rods", params={"cell_id": cell["id"]}).json()["items"]
        fixtures = c.get("/api/v1/fixtures", params={"cell_id": cell["id"]}).json()["items"]
    assert (robot["name"], robot["warning_level_mm"], robot["alarm_level_mm"]) == (
        "tx90-admin", 0.2, 0.4)  # fmt: skip
    assert robot["model"] == "staubli_tx90"  # the form preselects the API's default model
    assert [r["l2_mm"] for r in rods] == [350.0]
    assert len(fixtures) == 1 and fixtures[0]["positions_mm"][1] == [164.796, -1.234, -0.295]
    submit(card().get_by_role("button", name="Delete cell"))
    assert card().count() == 0
    with fleet.client() as c:
        assert c.get(f"/api/v1/cells/{cell['id']}").status_code == 404
