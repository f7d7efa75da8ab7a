"""End to end in a real chromium against a real ``multical serve`` (SQLite): a target set is
compensated and stored with version 1 through the API, version 2 is activated, the robot
page flags the program stale ("made for version 1, active is version 2"), an operator clicks
Recompensate and the page shows it current again; the gateway status's
``parameter_version_id`` follows the activation, and the program now names version 2.

A RAPID module the parser refuses is uploaded from the robot page's form: its error line names
the line and column, and nothing is stored. The good module is uploaded from the form (a file
chosen in the file input), shown current with its residual in mm; activating another version
makes it stale there, the operator recompensates it, and the page's download link gives the
module compensated with the new version, byte for byte as the library writes it. A module
with offline joint targets uploaded with the form's "computed with the nominal model" choice
is stored nominal, shown so in the table, and downloads with its joint targets compensated."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest

import multical
from multical.compensation import compensate_program
from tests.app.programs.controllers import calibrated, changed_lines, program
from tests.app.programs.targets import JOINTS_DEG, calibrations, known_targets
from tests.compensation import programs_support as ps
from tests.support.api import ok
from tests.support.dashboard import (
    FIXTURE_MM,
    admin_token,
    create_user,
    login,
    sqlite_server,
    without_3d_view,
)
from tests.support.liveserver import LiveServer

pytestmark = pytest.mark.browser
OPERATOR, OPERATOR_PASSWORD = "olga-programs", "olga-programs-password-1"


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    with sqlite_server(tmp_path_factory.mktemp("programs")) as server:
        yield server


@pytest.fixture(scope="module")
def token(live: LiveServer) -> str:
    """The admin's API token; the operator logs in to the pages."""
    create_user(live, OPERATOR, OPERATOR_PASSWORD, "operator")
    return admin_token(live)


def _robot_with_version(c: httpx.Client, cell_name: str, name: str, result: dict[str, Any]) -> int:
    """A new cell and robot with ``result`` as its active version; the robot's id."""
    cell = ok(c.post("/api/v1/cells", json={"name": cell_name}))["id"]
    robot = int(ok(c.post("/api/v1/robots", json={"cell_id": cell, "name": name}))["id"])
    v1 = ok(c.post(f"/api/v1/robots/{robot}/parameter-versions", json={"result": result}))
    ok(c.post(f"/api/v1/parameter-versions/{v1['id']}/activate"))
    return robot


@contextmanager
def _programs_page(browser: Any, live: LiveServer, robot: int) -> Iterator[Any]:
    """The robot's page, the operator logged in, its 3D view left empty (the programs card is
    under test, not the view)."""
    context = browser.new_context(viewport={"width": 1280, "height": 900}, base_url=live.url)
    context.set_default_timeout(120_000)  # ends only a hung test: the steps wait on state
    try:
        page = context.new_page()
        without_3d_view(page)
        login(page, OPERATOR, OPERATOR_PASSWORD, f"/robots/{robot}")
        yield page
    finally:
        context.close()


def _choose_program(page: Any, form: Any, name: str, text: str) -> None:
    """``text`` chosen in the upload form's file input as the file ``name`` (read into the
    hidden text field by static/api.js), and its file name filled in."""
    form.get_by_label("Program file").set_input_files(
        files=[{"name": name, "mimeType": "text/plain", "buffer": text.encode("utf-8")}]
    )
    page.wait_for_function("() => document.querySelector('#program-text').name === 'text'")
    form.get_by_label("File name").fill(name)


def test_a_stale_program_is_recompensated_from_the_robot_page(
    live: LiveServer, browser: Any, token: str
) -> None:
    v1_result, v2_result = calibrations()
    with httpx.Client(
        base_url=live.url, headers={"Authorization": f"Bearer {token}"}, timeout=120
    ) as c:
        cell = ok(c.post("/api/v1/cells", json={"name": "cell-programs"}))["id"]
        robot = ok(c.post("/api/v1/robots", json={"cell_id": cell, "name": "tx90-programs"}))["id"]
        ok(c.post("/api/v1/rods", json={"cell_id": cell, "l1_mm": 125, "l2_mm": 500,
                                        "gamma_deg": 90}))  # fmt: skip
        ok(c.post("/api/v1/fixtures", json={"cell_id": cell, "positions_mm": FIXTURE_MM}))
        gw_token = ok(c.post(f"/api/v1/cells/{cell}/gateway-tokens", json={}))["token"]
        versions = f"/api/v1/robots/{robot}/parameter-versions"
        v1 = ok(c.post(versions, json={"result": v1_result}))["id"]
        v2 = ok(c.post(versions, json={"result": v2_result}))["id"]
        ok(c.post(f"/api/v1/parameter-versions/{v1}/activate"))
        gateway = {"Authorization": f"Bearer {gw_token}"}
        assert ok(c.get("/api/v1/gateway/status", headers=gateway))["parameter_version_id"] == v1
        points = known_targets(v1_result, JOINTS_DEG)
        body = {"targets": points, "store": True, "name": "pallet pattern"}
        made = ok(c.post(f"/api/v1/robots/{robot}/compensate", json=body))
        assert made["parameter_version_id"] == v1 and made["n_reachable"] == 2
        program = made["program_id"]
        ok(c.post(f"/api/v1/parameter-versions/{v2}/activate"))
        assert ok(c.get("/api/v1/gateway/status", headers=gateway))["parameter_version_id"] == v2

        context = browser.new_context(viewport={"width": 1280, "height": 900}, base_url=live.url)
        context.set_default_timeout(120_000)  # ends only a hung test: the steps wait on state
        page = context.new_page()
        try:
            without_3d_view(page)  # the programs card is under test, not the view
            login(page, OPERATOR, OPERATOR_PASSWORD, f"/robots/{robot}")
            row = page.locator(f"#program-{program}")
            row.locator("td.state", has_text="STALE").wait_for()
            assert "pallet pattern" in row.inner_text()
            state = row.locator("td.state").inner_text()
            assert state == "STALE: made for version 1, active is version 2", state
            with page.expect_navigation():  # the button's call, then the page reloads
                row.get_by_role("button", name="Recompensate with v2").click()
            page.locator(f"#program-{program} td.state", has_text="current").wait_for()
            row = page.locator(f"#program-{program}")
            assert row.locator("td.state").inner_text() == "current"
            assert row.get_by_role("button").count() == 0  # nothing left to recompensate
            assert "2 of 2 reachable" in row.inner_text()
        finally:
            context.close()
        listed = ok(c.get(f"/api/v1/robots/{robot}/programs"))["items"]
        assert [(p["id"], p["parameter_version_id"], p["stale"]) for p in listed] == [
            (program, v2, False)
        ]


def test_a_rapid_module_uploaded_recompensated_and_downloaded_from_the_page(
    live: LiveServer, browser: Any, token: str, tmp_path: Path
) -> None:
    v1_result, v2_result = calibrated("abb_irb2600", 3), calibrated("abb_irb2600", 5)
    text, target_lines = program("rapid", v1_result)
    with httpx.Client(
        base_url=live.url, headers={"Authorization": f"Bearer {token}"}, timeout=120
    ) as c:
        cell = ok(c.post("/api/v1/cells", json={"name": "cell-rapid"}))["id"]
        robot = ok(c.post("/api/v1/robots", json={"cell_id": cell, "name": "irb-rapid"}))["id"]
        versions = f"/api/v1/robots/{robot}/parameter-versions"
        v1 = ok(c.post(versions, json={"result": v1_result}))["id"]
        v2 = ok(c.post(versions, json={"result": v2_result}))["id"]
        ok(c.post(f"/api/v1/parameter-versions/{v1}/activate"))

        context = browser.new_context(
            viewport={"width": 1280, "height": 900}, base_url=live.url, accept_downloads=True
        )
        context.set_default_timeout(120_000)  # ends only a hung test: the steps wait on state
        page = context.new_page()
        try:
            without_3d_view(page)  # the programs card is under test, not the view
            login(page, OPERATOR, OPERATOR_PASSWORD, f"/robots/{robot}")
            form = page.locator("#program-upload")
            # a module the parser refuses: the form says where, and nothing is stored
            bad = text.replace("MoveL pWeld1,", "MoveL Offs(pWeld1,0,0,10),", 1)
            _choose_program(page, form, "Bad.mod", bad)
            form.get_by_role("button", name="Compensate and store").click()
            error = page.locator("#program-upload-error", has_text="line 15, column 15")
            error.wait_for()
            assert "Program file Bad.mod" in error.inner_text(), error.inner_text()
            assert ok(c.get(f"/api/v1/robots/{robot}/programs"))["total"] == 0
            _choose_program(page, form, "Seam.mod", text)
            with page.expect_navigation():  # the form's call, then the page reloads
                form.get_by_role("button", name="Compensate and store").click()
            listed = ok(c.get(f"/api/v1/robots/{robot}/programs"))["items"]
            assert [(p["kind"], p["name"], p["parameter_version_id"]) for p in listed] == [
                ("rapid", "Seam.mod", v1)
            ]
            pid = listed[0]["id"]
            row = page.locator(f"#program-{pid}")
            row.locator("td.state", has_text="current").wait_for()
            cells = row.inner_text()
            assert f"{len(target_lines)} of {len(target_lines)} reachable" in cells, cells
            assert "0.0000 mm" in cells, cells  # the residual at round-off, with its unit

            ok(c.post(f"/api/v1/parameter-versions/{v2}/activate"))
            page.reload()
            state = row.locator("td.state").inner_text()
            assert state == "STALE: made for version 1, active is version 2", state
            with page.expect_navigation():
                row.get_by_role("button", name="Recompensate with v2").click()
            page.locator(f"#program-{pid} td.state", has_text="current").wait_for()
            with page.expect_download() as got:
                row.get_by_role("link", name="Download compensated").click()
            download = got.value
            assert download.suggested_filename == "Seam.mod"
            saved = tmp_path / "Seam.mod"
            download.save_as(saved)
        finally:
            context.close()
    lib = multical.load_result(v2_result)
    expected = compensate_program(text, "rapid", lib, lib.nominal).text
    assert saved.read_bytes() == expected.encode("utf-8")
    assert changed_lines(text, expected) == target_lines


def test_a_module_with_offline_joint_targets_uploaded_as_nominal_from_the_page(
    live: LiveServer, browser: Any, token: str
) -> None:
    """The form's joint-target choice, as taught by default, is sent with the upload: chosen
    "computed with the nominal model", the program is stored nominal, the table says so, and
    the download has its joint targets compensated as the library writes them."""
    result = calibrated("abb_irb2600", 3)
    lib = multical.load_result(result)
    text = ps.rapid_joint_program(lib)
    with httpx.Client(
        base_url=live.url, headers={"Authorization": f"Bearer {token}"}, timeout=120
    ) as c:
        robot = _robot_with_version(c, "cell-joints", "irb-joints", result)
        with _programs_page(browser, live, robot) as page:
            form = page.locator("#program-upload")
            choice = form.get_by_label("Joint targets")
            assert choice.input_value() == "as-taught"
            _choose_program(page, form, "Olp.mod", text)
            choice.select_option(label="computed with the nominal model (compensate)")
            with page.expect_navigation():
                form.get_by_role("button", name="Compensate and store").click()
            listed = ok(c.get(f"/api/v1/robots/{robot}/programs"))["items"]
            assert [(p["name"], p["joint_targets"]) for p in listed] == [("Olp.mod", "nominal")]
            pid = listed[0]["id"]
            cell_text = page.locator(f"#program-{pid} td.joint-targets").inner_text()
            assert cell_text == "compensated (nominal)", cell_text
        downloaded = c.get(f"/api/v1/programs/{pid}/download").content
    expected = compensate_program(text, "rapid", lib, lib.nominal, joint_targets="nominal").text
    assert downloaded == expected.encode("utf-8")
    assert expected != compensate_program(text, "rapid", lib, lib.nominal).text


def test_a_near_singular_target_needs_the_forms_joint_change_override(
    live: LiveServer, browser: Any, token: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A KRL target with axis 5 at 0.3 deg: the form's upload is refused, its error naming the
    target, its joint change and the 5 deg limit, and nothing is stored; with the form's joint
    change limit at 16 deg it is stored, and the table marks the limit as an override."""
    result = calibrated("kuka_kr16", 3)
    lib = multical.load_result(result)
    monkeypatch.setitem(ps.KRL_POINTS, "XP1", ([20, -80, 100, 30, 0.3, 50], 1, 3, "int"))
    text, _ = ps.krl_program(lib)
    with httpx.Client(
        base_url=live.url, headers={"Authorization": f"Bearer {token}"}, timeout=120
    ) as c:
        robot = _robot_with_version(c, "cell-singular", "kr16-wrist", result)
        with _programs_page(browser, live, robot) as page:
            form = page.locator("#program-upload")
            limit = form.get_by_label("Joint change limit, deg (empty: 5)")
            assert limit.input_value() == ""
            _choose_program(page, form, "WRIST.dat", text)
            form.get_by_role("button", name="Compensate and store").click()
            error = page.locator("#program-upload-error", has_text="target XP1: compensated")
            error.wait_for()
            said = error.inner_text()
            assert "joint 4 turns 15." in said and "the limit is 5 deg" in said, said
            assert ok(c.get(f"/api/v1/robots/{robot}/programs"))["total"] == 0
            limit.fill("16")
            with page.expect_navigation():
                form.get_by_role("button", name="Compensate and store").click()
            listed = ok(c.get(f"/api/v1/robots/{robot}/programs"))["items"]
            assert [(p["name"], p["max_joint_change_deg"]) for p in listed] == [("WRIST.dat", 16)]
            shown = page.locator(f"#program-{listed[0]['id']} td.joint-change-limit").inner_text()
            assert shown == "16 deg, override", shown
