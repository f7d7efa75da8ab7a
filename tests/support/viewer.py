"""The 3D view's tests' helpers: the viewer's scene summary (``GET /api/v1/viewer/scene``)
as a browser's login sees it, a view page opened, and the view panel's robot field."""

from __future__ import annotations

from typing import Any

from tests.support.dashboard import Fleet
from tests.support.waits import wait_until

# the browser's own waits: software WebGL on a loaded two-core machine renders a frame in
# seconds, not milliseconds (a bound on a failure, not a synchronisation)
SLOW_MS = 180_000


def viewer_clients(fleet: Fleet) -> list[dict[str, Any]]:
    with fleet.client() as c:
        scene = c.get("/api/v1/viewer/scene")
    assert scene.status_code == 200, scene.text
    return list(scene.json()["clients"])


def view_of(fleet: Fleet, robot_id: int, **match: Any) -> dict[str, Any]:
    """The one open view of ``robot_id`` (matching ``match``), once the viewer has it."""

    seen: list[Any] = []
    matched = [0]

    def probe() -> dict[str, Any] | None:
        seen[:] = viewer_clients(fleet)
        wanted = {"robot_id": robot_id, **match}
        found = [v for v in seen if all(v[k] == x for k, x in wanted.items())]
        matched[0] = len(found)
        # exactly one: a closed page's view leaves the list once the viewer sees its socket
        # close (tests/viewer/test_view_lifecycle.py), so two for the whole wait is a failure
        return found[0] if len(found) == 1 else None

    try:
        return dict(
            wait_until(probe, f"the view of robot {robot_id} {match}", timeout_s=300, every_s=0.2)
        )
    except AssertionError as exc:  # say what the viewer had instead (a CI run timed out here)
        brief = [
            {k: v.get(k) for k in ("client_id", "robot_id", "embedded", "session_id")} for v in seen
        ]
        many = f"{matched[0]} views matched" if matched[0] > 1 else "none matched"
        raise AssertionError(f"{exc} ({many}); the viewer's views: {brief}") from None


def open_view(page: Any, url: str) -> None:
    """Navigate to a view page (its HTML is large: do not wait for every subresource)."""
    page.goto(url, wait_until="domcontentloaded")


def robot_field(page: Any) -> Any:
    return page.get_by_label("Robot", exact=True)


def shows_robot(page: Any, label: str) -> bool:
    return bool(robot_field(page).input_value() == label)


def pick_robot(page: Any, label: str) -> None:
    robot_field(page).click()
    page.get_by_role("option", name=label).click()
