"""The dashboard in a real chromium against a real server: login, every page rendered (with a
screenshot for the README), usable at tablet width, and alarm acknowledgement via the API."""

from __future__ import annotations

from typing import Any

import pytest
from dashhelp import ADMIN, Fleet, login, shot
from liveserver import LiveServer
from sqlalchemy import create_engine, text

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
    assert "wrong username or password" in page.locator("#flash").inner_text()
    assert "/login" in page.url


def test_login_then_fleet_shows_every_cell(page: Any, fleet: Fleet) -> None:
    login(page, next_path="/")
    rows = page.locator("table.fleet tbody tr")
    assert rows.count() == len(fleet.cells)
    assert page.locator("tr[data-cell='cell-1'] a").inner_text() == "cell-1"
    assert "never" in page.locator("tr[data-cell='cell-2']").inner_text()  # no check yet
    shot(page, "fleet")


PAGES = {
    "robot": "/robots/{robot}",
    "sessions": "/sessions",
    "session": "/sessions/{session}",
    "jobs": "/jobs",
    "alarms": "/alarms?state=all",
    "users": "/admin/users",
    "tokens": "/admin/tokens",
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
    shot(page, name)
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
    assert page.locator("#alarm-count").inner_text() != ""
    shot(page, "alarms")
    card.get_by_label("Comment (optional)").fill("checked the rod, recalibrating")
    card.get_by_role("button", name="Acknowledge").click()
    page.wait_for_selector(f"#alarm-{alarm_id}[data-state='acknowledged']")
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
    login(page, next_path=f"/robots/{rid}")
    page.get_by_label("Warning level (mm)").fill("0.25")
    page.get_by_label("Alarm level (mm)").fill("0.45")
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
