"""The 3D view's panel in a real chromium through the app's proxy: embedded in the robot page
collapsed, opened on its robot; two browsers each keep the robot they chose (one scene per
browser, not one shared by all)."""

from __future__ import annotations

from functools import partial
from typing import Any

import pytest

from tests.support.dashboard import Fleet, login
from tests.support.liveserver import LiveServer
from tests.support.viewer import (
    SLOW_MS,
    open_view,
    pick_robot,
    robot_field,
    shows_robot,
    view_of,
    viewer_clients,
)
from tests.support.waits import wait_until

pytestmark = pytest.mark.browser


@pytest.fixture
def page(page: Any) -> Any:
    page.set_default_timeout(SLOW_MS)
    return page


def _newest_session(fleet: Fleet, robot_id: int) -> int | None:
    with fleet.client() as c:
        r = c.get("/api/v1/sessions", params={"robot_id": robot_id, "limit": 200})
    assert r.status_code == 200, r.text
    ids = [s["id"] for s in r.json()["items"] if s["n_readings"] > 0]
    return max(ids, default=None)


def test_the_robot_page_embeds_the_view_with_its_panel_collapsed(page: Any, fleet: Fleet) -> None:
    rid = fleet.robots["cell-2"]
    login(page, next_path=f"/robots/{rid}")
    frame = page.frame_locator("iframe.viewer")
    frame.locator("canvas").first.wait_for()
    view = view_of(fleet, rid, embedded=True)
    # not pinned: it follows the robot's newest session with readings (the worker's other
    # tests may have added checks to this robot of the shared fleet)
    assert view["calibrated"] is False and view["session_id"] == _newest_session(fleet, rid)
    # collapsed: the panel shows its title only; its controls appear when it is opened
    frame.get_by_text("MultiCal").first.wait_for()
    assert robot_field(frame).count() == 0
    frame.get_by_text("MultiCal").first.click()
    wait_until(
        lambda: robot_field(frame).input_value() == f"{rid}: tx90-cell-2",
        "the panel opened",
        timeout_s=300,
        every_s=0.2,
    )
    open_view(page, f"/viser/?robot_id={rid}")  # alone: the panel is open from the start
    robot_field(page).wait_for()
    assert robot_field(page).is_visible()


def test_two_browsers_each_keep_their_own_robot(
    browser: Any, live: LiveServer, fleet: Fleet
) -> None:
    r1, r2 = fleet.robots["cell-1"], fleet.robots["cell-2"]
    label1, label2 = f"{r1}: tx90-cell-1", f"{r2}: tx90-cell-2"
    contexts = [
        browser.new_context(viewport={"width": 1280, "height": 800}, base_url=live.url)
        for _ in range(2)
    ]
    try:
        a, b = (ctx.new_page() for ctx in contexts)
        for pg, rid in ((a, r1), (b, r2)):
            pg.set_default_timeout(SLOW_MS)
            login(pg, next_path="/")
            open_view(pg, f"/viser/?robot_id={rid}")
            pg.get_by_text("Error map").first.wait_for()
        for pg, label in ((a, label1), (b, label2)):
            wait_until(
                partial(shows_robot, pg, label), f"{label} shown", timeout_s=300, every_s=0.2
            )
        # B opening robot 2 left A on robot 1 (one shared scene switched both)
        assert robot_field(a).input_value() == label1
        # each changes its own: A to robot 2, then B to robot 1
        pick_robot(a, label2)
        wait_until(
            lambda: robot_field(a).input_value() == label2,
            "A on robot 2",
            timeout_s=300,
            every_s=0.2,
        )
        pick_robot(b, label1)
        wait_until(
            lambda: robot_field(b).input_value() == label1,
            "B on robot 1",
            timeout_s=300,
            every_s=0.2,
        )
        assert robot_field(a).input_value() == label2
        views = {v["client_id"]: v["robot_id"] for v in viewer_clients(fleet)}
        assert sorted(views.values()).count(r1) >= 1 and sorted(views.values()).count(r2) >= 1
    finally:
        for ctx in contexts:
            ctx.close()
