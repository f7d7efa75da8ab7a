"""The approval gate in the browser: a candidate that failed its validation cannot be
approved by an operator; an admin's override needs a written reason, states the numbers
in its confirmation and lands in the audit log; the page updates in place (the embedded 3D
view stays the same element).

The candidate is real: a recalibration of cell-1 run through the API, with the virtual cell
as its gateway. It fails because the robot's warning level is set to 1 um (the sensors'
resolution) before the service validates it, so the largest validation error, whatever it
is, lies above the line; the numbers the page shows are the service's.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from dashhelp import Fleet, create_user, login
from gatewayhelp import Gateway
from liveserver import LiveServer

pytestmark = [pytest.mark.browser, pytest.mark.slow]  # one recalibration: ~2 min on two cores

OPERATOR, OPERATOR_PASSWORD = "olga", "olga-password-1"
STRICT_WARNING_MM = 0.001


def _ok(r: httpx.Response) -> Any:
    assert r.status_code < 300, (r.request.method, r.request.url, r.status_code, r.text)
    return r.json() if r.content else None


def _wait(c: httpx.Client, recal_id: int, done: Any, deadline_s: float = 300) -> dict[str, Any]:
    """Poll the recalibration until ``done(r)``; mount at each position it asks for."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        r = _ok(c.get(f"/api/v1/recalibrations/{recal_id}"))
        if done(r):
            return dict(r)
        assert r["state"] not in ("failed", "cancelled", "rejected"), r
        time.sleep(0.5)  # a poll period; the loop waits on the state, with a deadline
    raise AssertionError(f"recalibration {recal_id} did not get there: {r}")


def _mount_asked(r: dict[str, Any]) -> bool:
    """Awaiting a mount with the cell stopped for it (the page shows the mount button)."""
    return bool(r["state"] == "awaiting_mount" and not r["mount_waiting"])


@pytest.fixture(scope="module")
def failed_candidate(live: LiveServer, fleet: Fleet) -> Iterator[dict[str, Any]]:
    create_user(live, OPERATOR, OPERATOR_PASSWORD, "operator")
    rid, cid = fleet.robots["cell-1"], fleet.cells["cell-1"]
    with fleet.client() as c:
        warning_mm = _ok(c.get(f"/api/v1/robots/{rid}"))["warning_level_mm"]
        token = _ok(c.post(f"/api/v1/cells/{cid}/gateway-tokens", json={"name": "gate"}))
        gateway = Gateway(live.url, token["token"], seed=3)
        gateway.start()
        try:
            recal = _ok(
                c.post("/api/v1/recalibrations", json={"robot_id": rid, "n_configurations": 20})
            )
            for _ in range(5):
                r = _wait(c, recal["id"], _mount_asked)
                body = {"position": r["current_position"]}
                _ok(c.post(f"/api/v1/recalibrations/{recal['id']}/confirm-mount", json=body))
                if r["progress"]["positions_done"] == 4:  # the last mount: before the solve
                    _ok(
                        c.patch(
                            f"/api/v1/robots/{rid}", json={"warning_level_mm": STRICT_WARNING_MM}
                        )
                    )
            r = _wait(c, recal["id"], lambda r: r["state"] == "awaiting_approval")
            assert r["verdict"]["passed"] is False and r["validation"]["passed"] is False, r
            yield r
        finally:
            gateway.halt()
            c.patch(f"/api/v1/robots/{rid}", json={"warning_level_mm": warning_mm})


def test_an_operator_cannot_approve_a_failed_candidate(
    page: Any, fleet: Fleet, failed_candidate: dict[str, Any]
) -> None:
    recal = failed_candidate
    login(page, OPERATOR, OPERATOR_PASSWORD, next_path=f"/jobs/{recal['id']}")
    assert page.locator("#verdict-result").inner_text() == "FAILED"
    table = page.locator("#verdict-table").inner_text()
    assert f"{recal['verdict']['after_max_mm']:.3f} mm" in table
    assert f"{STRICT_WARNING_MM:.3f} mm" in table
    assert page.locator("#target-errors tbody tr").count() == len(
        recal["verdict"]["errors_after_mm"]
    )
    # no normal approval, no override for an operator; measuring again is offered
    assert page.get_by_role("button", name="Approve and activate").count() == 0
    assert page.locator("#override").count() == 0
    assert page.get_by_role("button", name="Measure again").is_visible()
    assert "cannot be approved" in page.locator("#gate-refusal").inner_text()
    # and the API refuses the operator even when the page is bypassed
    status = page.evaluate(
        """async (url) => {
            const csrf = decodeURIComponent(document.cookie.split('; ')
                .find((x) => x.startsWith('multical_csrf=')).split('=')[1]);
            const r = await fetch(url, {method: 'POST', credentials: 'same-origin',
                headers: {'X-CSRF-Token': csrf, 'Content-Type': 'application/json'},
                body: JSON.stringify({override: true, reason: 'I am only an operator here'})});
            return r.status;
        }""",
        f"/api/v1/recalibrations/{recal['id']}/approve",
    )
    assert status == 403
    with fleet.client() as c:
        assert _ok(c.get(f"/api/v1/recalibrations/{recal['id']}"))["state"] == "awaiting_approval"


def test_an_admin_override_needs_a_reason_and_lands_in_the_audit_log(
    page: Any, fleet: Fleet, failed_candidate: dict[str, Any]
) -> None:
    recal, verdict = failed_candidate, failed_candidate["verdict"]
    dialogs: list[str] = []
    page.on("dialog", lambda d: dialogs.append(d.message))  # the fixture accepts them
    login(page, next_path=f"/jobs/{recal['id']}")
    page.evaluate("window.viewerFrame = document.getElementById('job-viewer-frame')")
    assert page.get_by_role("button", name="Approve and activate").count() == 0
    page.locator("#override summary").click()
    form = page.locator("form[data-job-form='override']")
    # without a reason (or with too short a one) the form does not go out
    page.get_by_label("I override the failed validation").check()
    page.get_by_role("button", name="Override and activate").click()
    page.get_by_label(re.compile("Why activate parameters")).fill("because")
    page.get_by_role("button", name="Override and activate").click()
    assert form.evaluate("f => f.checkValidity()") is False
    assert dialogs == []
    with fleet.client() as c:
        assert _ok(c.get(f"/api/v1/recalibrations/{recal['id']}"))["state"] == "awaiting_approval"
    reason = "line trial at reduced speed; the customer accepts it until the next service"
    page.get_by_label(re.compile("Why activate parameters")).fill(reason)
    page.get_by_role("button", name="Override and activate").click()
    page.wait_for_selector("#job[data-state='active']", timeout=30_000)
    # the confirmation stated the numbers
    assert len(dialogs) == 1, dialogs
    assert f"{verdict['after_max_mm']:.3f} mm" in dialogs[0] and "FAILED" in dialogs[0]
    assert f"warning {STRICT_WARNING_MM:.3f} mm" in dialogs[0]
    approved = page.locator("#job-approved").inner_text()
    assert "Approved by alice" in approved and reason in approved
    # the page changed in place: the embedded 3D view is the same element
    assert page.evaluate("document.getElementById('job-viewer-frame') === window.viewerFrame")
    with fleet.client() as c:
        entries = _ok(c.get("/api/v1/audit", params={"limit": 500}))["items"]
        versions = _ok(c.get(f"/api/v1/robots/{fleet.robots['cell-1']}/parameter-versions"))
    override = [e for e in entries if e["action"] == "parameter_version.override"]
    assert len(override) == 1, override
    assert override[0]["entity_id"] == recal["candidate_version_id"]
    assert override[0]["details"]["reason"] == reason
    active = [v["id"] for v in versions["items"] if v["status"] == "active"]
    assert active == [recal["candidate_version_id"]]
