"""A tracker session in the 3D view, end to end in a real chromium against a real ``multical
serve`` (SQLite) and its viewer: a simulated TX90 tracker session (test_tracker_gate.py's) is
uploaded through the API for a never-calibrated robot, the server's own queue identifies it
and records the candidate's verdict; the session page's "Open in the 3D view" link opens the
view of that session, which draws one point per calibration and per held-out reading of the
API's split, names the quantity ("residual, mm") and the candidate, and shows the API's
held-out mean and max in its table, label and scene report."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.support.api import ok
from tests.support.dashboard import (
    ADMIN,
    FIXTURE_MM,
    PASSWORD,
    admin_token,
    login,
    shot,
    sqlite_server,
)
from tests.support.liveserver import LiveServer
from tests.support.tracker import N_POINTS, simulated_document
from tests.support.waits import wait_until

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    with sqlite_server(tmp_path_factory.mktemp("viewer-tracker")) as server:
        yield server


@pytest.fixture(scope="module")
def token(live: LiveServer) -> str:
    return admin_token(live)


def _view_of(c: httpx.Client, session_id: int, version_id: int) -> dict[str, Any]:
    """The one open view drawing tracker session ``session_id`` with version ``version_id``."""

    def probe() -> dict[str, Any] | None:
        clients = ok(c.get("/api/v1/viewer/scene"))["clients"]
        found = [
            v for v in clients
            if (v.get("tracker") or {}).get("session_id") == session_id
            and (v.get("tracker") or {}).get("version_id") == version_id
            and any(n["name"] == "/tracker/label" for n in v["nodes"])
        ]  # fmt: skip
        return found[0] if len(found) == 1 else None

    return dict(wait_until(probe, f"the view of session {session_id}", timeout_s=300, every_s=0.5))


def test_a_tracker_session_in_the_3d_view_has_the_apis_split_and_verdict_numbers(
    live: LiveServer, browser: Any, token: str
) -> None:
    with httpx.Client(
        base_url=live.url, headers={"Authorization": f"Bearer {token}"}, timeout=120
    ) as c:
        cell = ok(c.post("/api/v1/cells", json={"name": "cell-tracker"}))["id"]
        robot = ok(c.post("/api/v1/robots", json={"cell_id": cell, "name": "tx90-tracker"}))["id"]
        ok(
            c.post(
                "/api/v1/rods", json={"cell_id": cell, "l1_mm": 125, "l2_mm": 500, "gamma_deg": 90}
            )
        )
        ok(c.post("/api/v1/fixtures", json={
            "cell_id": cell, "positions_mm": FIXTURE_MM, "home_position": 1,
            "base_origin_mm": [400.0, 0.0, 0.0], "base_yaw_deg": 0.0,
        }))  # fmt: skip
        up = ok(c.post(f"/api/v1/robots/{robot}/tracker-sessions", json=simulated_document()))
        sid = up["session_id"]

        def solved() -> dict[str, Any] | None:
            rec = ok(c.get(f"/api/v1/recalibrations/{up['id']}"))
            assert rec["state"] in ("solving", "awaiting_approval"), rec.get("reason")
            return dict(rec) if rec["state"] == "awaiting_approval" else None

        rec = wait_until(solved, f"recalibration {up['id']}'s candidate", timeout_s=600)
        val, version_id = rec["validation"], rec["candidate_version_id"]
        version = ok(c.get(f"/api/v1/parameter-versions/{version_id}"))["version"]
        assert val["n_readings"] + val["n_held_out"] == N_POINTS

        context = browser.new_context(viewport={"width": 1280, "height": 900}, base_url=live.url)
        context.set_default_timeout(300_000)  # ends only a hung test: the steps wait on state
        page = context.new_page()
        try:
            login(page, ADMIN, PASSWORD, f"/sessions/{sid}")
            with context.expect_page() as opened:
                page.locator("#session-3d").click()
            view_page = opened.value
            view_page.wait_for_function("() => document.body.innerText.includes('residual, mm')")
            view = _view_of(c, sid, version_id)
            nodes = {n["name"]: n for n in view["nodes"]}
            assert nodes["/tracker/calibration"]["points"] == val["n_readings"]
            assert nodes["/tracker/held_out"]["points"] == val["n_held_out"]
            assert nodes["/tracker/residuals"]["points"] == N_POINTS
            shown = view["tracker"]
            assert shown["version"] == version
            assert shown["held_out_mean_mm"] == pytest.approx(val["after_mean_mm"], abs=1e-9)
            assert shown["held_out_max_mm"] == pytest.approx(val["after_max_mm"], abs=1e-9)
            label = nodes["/tracker/label"]["text"]
            assert label == (
                f"tracker session {sid}, candidate v{version} (made from this session): "
                f"residual, mm, held out mean {val['after_mean_mm']:.3f}, "
                f"max {val['after_max_mm']:.3f}"
            ), label
            for what, mm in (("mean", val["after_mean_mm"]), ("max", val["after_max_mm"])):
                row = view_page.get_by_role("row").filter(
                    has_text=f"tracker held out, v{version}: {what}"
                )
                assert row.inner_text().split()[-1] == f"{mm:.3f}"
            assert view["colour_scale"]["max_mm"] >= val["after_max_mm"]
            assert nodes["/legend/title"]["text"] == "TCP error and tracker residual, mm"
            shot(view_page, "viewer-tracker")
        finally:
            context.close()
