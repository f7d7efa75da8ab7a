"""A compensated program in the 3D view, end to end in a real chromium against a real
``multical serve`` (SQLite) and its viewer: an ABB RAPID module is uploaded through the API
and a target set with one target out of reach is compensated and stored; the robot page's
programs panel shows each one's correction (max, mean, unreachable count) as the library
computes it from the API's own texts; its "Show in 3D" link opens the view of that program,
which draws one point per target of the API's count, names the quantity ("correction, mm")
and shows the same max in its legend, label and table; the target set's view marks its
unreachable target apart."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest

from multical.compensation.programs import parse_program
from tests.app.programs.controllers import calibrated, program
from tests.app.programs.targets import JOINTS_DEG, known_targets
from tests.support.api import ok
from tests.support.dashboard import (
    ADMIN,
    PASSWORD,
    admin_token,
    login,
    shot,
    sqlite_server,
)
from tests.support.liveserver import LiveServer
from tests.support.waits import wait_until

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    with sqlite_server(tmp_path_factory.mktemp("viewer-program")) as server:
        yield server


@pytest.fixture(scope="module")
def token(live: LiveServer) -> str:
    return admin_token(live)


def _tool_points_mm(text: str) -> np.ndarray:
    """The RAPID module's tool points in the robot base, mm, by the library's reader."""
    return np.array(
        [(t.T_base_frame @ t.T_frame_tool)[:3, 3] for t in parse_program(text, "rapid")]
    )


def _expected(detail: dict[str, Any]) -> tuple[float, float, int]:
    """(max, mean correction mm over the reachable targets, unreachable count) of a stored
    program, from the API's source and compensated texts."""
    if detail["kind"] == "rapid":
        c = np.linalg.norm(
            _tool_points_mm(detail["compensated"]) - _tool_points_mm(detail["source"]), axis=1
        )
        return float(c.max()), float(c.mean()), 0
    given = json.loads(detail["source"])["targets"]
    answers = json.loads(detail["compensated"])
    c = np.array([
        np.linalg.norm([a[k] - t[k] for k in ("x_mm", "y_mm", "z_mm")])
        for t, a in zip(given, answers, strict=True) if a["reachable"]
    ])  # fmt: skip
    return float(c.max()), float(c.mean()), sum(not a["reachable"] for a in answers)


def _view_of(c: httpx.Client, program_id: int) -> dict[str, Any]:
    """The one open view showing ``program_id``, once it has drawn it."""

    def probe() -> dict[str, Any] | None:
        clients = ok(c.get("/api/v1/viewer/scene"))["clients"]
        found = [
            v for v in clients
            if (v.get("program") or {}).get("program_id") == program_id
            and any(n["name"] == "/program/label" for n in v["nodes"])
        ]  # fmt: skip
        return found[0] if len(found) == 1 else None

    return dict(wait_until(probe, f"the view of program {program_id}", timeout_s=300, every_s=0.5))


def test_a_program_in_the_3d_view_has_the_pages_and_the_apis_numbers(
    live: LiveServer, browser: Any, token: str
) -> None:
    result = calibrated("abb_irb2600", 3)
    text, target_lines = program("rapid", result)
    far = {"name": "far", "x_mm": 5000.0, "y_mm": 0.0, "z_mm": 300.0}  # out of any reach
    with httpx.Client(
        base_url=live.url, headers={"Authorization": f"Bearer {token}"}, timeout=120
    ) as c:
        cell = ok(c.post("/api/v1/cells", json={"name": "cell-seam"}))["id"]
        robot = ok(c.post("/api/v1/robots", json={"cell_id": cell, "name": "irb-seam",
                                                  "model": "abb_irb2600"}))["id"]  # fmt: skip
        v1 = ok(c.post(f"/api/v1/robots/{robot}/parameter-versions", json={"result": result}))
        ok(c.post(f"/api/v1/parameter-versions/{v1['id']}/activate"))
        seam = ok(
            c.post(f"/api/v1/robots/{robot}/programs", json={"text": text, "name": "Seam.mod"})
        )
        assert seam["n_targets"] == len(target_lines)
        targets = [*known_targets(result, JOINTS_DEG), far]
        body = {"targets": targets, "store": True, "name": "probe points"}
        made = ok(c.post(f"/api/v1/robots/{robot}/compensate", json=body))
        # the far one out of reach; the others at the calibrated model's own frames (a TX90's
        # joints: the IRB 2600's limits may leave one of them out of reach too)
        assert made["n_targets"] == 3 and made["n_reachable"] >= 1
        assert not made["targets"][-1]["reachable"]
        listed = {p["id"]: p for p in ok(c.get(f"/api/v1/robots/{robot}/programs"))["items"]}
        details = {pid: ok(c.get(f"/api/v1/programs/{pid}")) for pid in listed}
        expected = {pid: _expected(d) for pid, d in details.items()}
        seam_max, seam_mean, _ = expected[seam["id"]]
        assert seam_max > 0.1  # the version corrects the module by a visible amount

        context = browser.new_context(viewport={"width": 1280, "height": 900}, base_url=live.url)
        context.set_default_timeout(300_000)  # ends only a hung test: the steps wait on state
        page = context.new_page()
        try:
            login(page, ADMIN, PASSWORD, f"/robots/{robot}")
            for pid, (top, mean, unreachable) in expected.items():
                row = page.locator(f"#program-{pid}")
                assert row.locator(".correction-max").inner_text() == f"{top:.3f} mm"
                assert row.locator(".correction-mean").inner_text() == f"{mean:.3f} mm"
                n = listed[pid]["n_targets"] - listed[pid]["n_reachable"]
                assert row.locator(".unreachable").inner_text() == str(unreachable) == str(n)
            page.set_viewport_size({"width": 768, "height": 1024})  # the column fits a tablet
            overflow = page.evaluate("() => document.documentElement.scrollWidth - innerWidth")
            assert overflow <= 0, f"the robot page is {overflow} px wider than 768 px"

            with context.expect_page() as opened:
                page.locator(f"#program-{seam['id']}").get_by_role(
                    "link", name="Show in 3D"
                ).click()
            view_page = opened.value
            view_page.wait_for_url(
                re.compile(rf"/viser/view/{robot}/latest/full/program/{seam['id']}/")
            )
            view_page.wait_for_function("() => document.body.innerText.includes('correction, mm')")
            view = _view_of(c, seam["id"])
            nodes = {n["name"]: n for n in view["nodes"]}
            drawn = nodes["/program/nominal"]["points"]
            assert drawn == nodes["/program/compensated"]["points"] == seam["n_targets"]
            assert "/program/unreachable" not in nodes
            shown = view["program"]
            assert shown["max_correction_mm"] == pytest.approx(seam_max, abs=1e-9)
            assert shown["mean_correction_mm"] == pytest.approx(seam_mean, abs=1e-9)
            legend = f"max {seam_max:.3f} mm, mean {seam_mean:.3f} mm"
            view_page.wait_for_function(f"() => document.body.innerText.includes({legend!r})")
            label = nodes["/program/label"]["text"]
            assert label == f"Seam.mod (v1): correction, mm, max {seam_max:.3f}", label
            table = view_page.get_by_role("row").filter(has_text="program Seam.mod: correction max")
            assert table.inner_text().split()[-1] == f"{seam_max:.3f}"
            assert view["colour_scale"]["max_mm"] >= seam_max
            shot(view_page, "viewer-program")

            # the target set in the same view: its unreachable target marked apart
            probe = made["program_id"]
            view_page.goto(
                f"/viser/?robot_id={robot}&program_id={probe}", wait_until="domcontentloaded"
            )
            view = _view_of(c, probe)
            nodes = {n["name"]: n for n in view["nodes"]}
            unreachable = made["n_targets"] - made["n_reachable"]
            assert nodes["/program/unreachable"]["points"] == unreachable
            assert nodes["/program/nominal"]["points"] == made["n_reachable"]
            assert view["program"]["max_correction_mm"] == pytest.approx(
                expected[probe][0], abs=1e-9
            )
            view_page.wait_for_function(
                f"() => document.body.innerText.includes('{unreachable} unreachable')"
            )
        finally:
            context.close()
