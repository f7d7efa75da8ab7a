"""The API tokens page in a real chromium: a user makes a programming token with the form
(the secret shown once), the list shows its scope, and the token reaches what an
offline-programming system calls and nothing else."""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from tests.support.dashboard import Fleet, login

pytestmark = pytest.mark.browser


def test_a_programming_token_made_on_the_page(page: Any, fleet: Fleet) -> None:
    login(page, next_path="/tokens")
    page.get_by_label("Name").fill("olp-from-page")
    page.get_by_label("Scope").select_option("programming")
    page.get_by_role("button", name="Create token").click()
    secret_line = page.locator("#token-secret")
    secret_line.get_by_text("API token (copy it now").wait_for()
    secret = secret_line.inner_text().rsplit(": ", 1)[1].strip()
    assert secret.startswith("mco_")

    page.reload()
    row = page.locator("tr", has_text="olp-from-page")
    assert row.locator("td.scope").inner_text() == "programming"

    robot = fleet.robots["cell-1"]
    with httpx.Client(
        base_url=fleet.url, headers={"Authorization": f"Bearer {secret}"}, timeout=60.0
    ) as olp:
        assert olp.get(f"/api/v1/robots/{robot}").status_code == 200
        r = olp.patch(f"/api/v1/robots/{robot}", json={"name": "x", "reason": "from the page"})
        assert r.status_code == 403 and "programming scope" in r.json()["detail"]
    token_id = row.get_attribute("data-token")
    with fleet.client() as admin:  # the fleet is shared with the other page tests
        assert admin.delete(f"/api/v1/tokens/{token_id}").status_code == 200
