"""Arrange a small fleet through the public API of a live server, and browser helpers.

Two cells: ``cell-1`` with a calibrated TX90 (a simulated calibration session uploaded,
calibrated here with the library, recorded and activated as version 1, plus a check-kind
session so the error map has check points) and ``cell-2`` with a TX90 never calibrated.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from tests.support.api import ok
from tests.support.liveserver import LiveServer, multical

CHROMIUM = "/usr/bin/chromium"
# the README's screenshots are rewritten only on request (MULTICAL_UPDATE_SCREENSHOTS=1), so a
# test run leaves the checkout clean; otherwise they go to a temporary folder
IMG_DIR = (
    Path(__file__).resolve().parents[2] / "docs" / "img"
    if os.environ.get("MULTICAL_UPDATE_SCREENSHOTS") == "1"
    else Path(tempfile.gettempdir()) / "multical-screenshots"
)
ADMIN, PASSWORD = "alice", "alice-password-1"
FIXTURE_MM = [
    [0.0, 0.0, 0.0],
    [164.796, -1.234, -0.295],
    [83.911, 191.802, -0.584],
    [2.836, 384.875, -0.434],
    [167.969, 384.015, -1.195],
]


@dataclass
class Fleet:
    url: str
    token: str
    cells: dict[str, int] = field(default_factory=dict)
    robots: dict[str, int] = field(default_factory=dict)
    sessions: dict[str, int] = field(default_factory=dict)
    n_readings: dict[str, int] = field(default_factory=dict)
    versions: dict[str, int] = field(default_factory=dict)

    def client(self) -> httpx.Client:
        return httpx.Client(
            base_url=self.url, headers={"Authorization": f"Bearer {self.token}"}, timeout=60.0
        )


def simulated(tmp: Path, seed: int, per_position: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """A simulated TX90 session (multical.session/1) and its calibration (multical.result/1)."""
    s, r = tmp / f"s{seed}.json", tmp / f"r{seed}.json"
    cli = [sys.executable, "-m", "multical.cli"]
    subprocess.run(
        [*cli, "simulate", "-o", str(s), "--seed", str(seed), "--per-position", str(per_position)],
        check=True,
        capture_output=True,
    )
    subprocess.run([*cli, "calibrate", str(s), "-o", str(r)], check=True, capture_output=True)
    return json.loads(s.read_text()), json.loads(r.read_text())


@contextmanager
def sqlite_server(folder: Path) -> Iterator[LiveServer]:
    """``multical serve`` on a new SQLite database in ``folder``, stopped afterwards."""
    server = LiveServer(f"sqlite:///{folder / 'multical.sqlite3'}", folder)
    try:
        yield server
    finally:
        server.stop()


def admin_token(live: LiveServer) -> str:
    """The API token of the admin ``ADMIN`` (made here by the admin CLI)."""
    create_user(live, ADMIN, PASSWORD, "admin")
    return multical(live.env, "admin", "create-token", "--user", ADMIN).split()[-1]


def create_user(live: LiveServer, username: str, password: str, role: str) -> None:
    """A user made by the admin CLI (the password on stdin, as a person would type it)."""
    multical(live.env, "admin", "create-user", username, "--role", role, "--password-stdin",
             stdin=password + "\n")  # fmt: skip


def arrange(live: LiveServer) -> Fleet:
    create_user(live, ADMIN, PASSWORD, "admin")
    token = multical(live.env, "admin", "create-token", "--user", ADMIN).split()[-1]
    fleet = Fleet(live.url, token)
    tmp = live.log.parent
    with fleet.client() as c:
        for name in ("cell-1", "cell-2"):
            cell = ok(c.post("/api/v1/cells", json={"name": name}))
            robot = ok(
                c.post("/api/v1/robots", json={"cell_id": cell["id"], "name": f"tx90-{name}"})
            )
            ok(
                c.post(
                    "/api/v1/rods",
                    json={"cell_id": cell["id"], "l1_mm": 125, "l2_mm": 500, "gamma_deg": 90},
                )
            )
            ok(
                c.post(
                    "/api/v1/fixtures",
                    json={"cell_id": cell["id"], "positions_mm": FIXTURE_MM, "home_position": 1},
                )
            )
            fleet.cells[name], fleet.robots[name] = cell["id"], robot["id"]
        session, result = simulated(tmp, seed=3, per_position=8)
        ms = ok(
            c.post(
                "/api/v1/sessions",
                json={"cell_id": fleet.cells["cell-1"], "kind": "calibration", "session": session},
            )
        )
        fleet.sessions["calibration"], fleet.n_readings["calibration"] = (
            ms["id"],
            len(session["measurements"]),
        )
        version = ok(
            c.post(
                f"/api/v1/robots/{fleet.robots['cell-1']}/parameter-versions",
                json={"result": result, "session_id": ms["id"]},
            )
        )
        ok(c.post(f"/api/v1/parameter-versions/{version['id']}/activate"))
        fleet.versions["cell-1"] = version["id"]
        check_doc, _ = simulated(tmp, seed=3, per_position=2)  # the same robot
        ck = ok(
            c.post(
                "/api/v1/sessions",
                json={"cell_id": fleet.cells["cell-1"], "kind": "check", "session": check_doc},
            )
        )
        fleet.sessions["check"], fleet.n_readings["check"] = (
            ck["id"],
            len(check_doc["measurements"]),
        )
    return fleet


def login(page: Any, username: str = ADMIN, password: str = PASSWORD, next_path: str = "/") -> None:
    page.goto(f"/login?next={next_path}")
    page.get_by_label("User name").fill(username)
    page.get_by_label("Password").fill(password)
    page.get_by_role("button", name="Log in").click()
    page.wait_for_url(lambda url: "/login" not in url)
    assert page.url.endswith(next_path), (page.url, next_path)


def without_3d_view(page: Any) -> None:
    """For a test of a page's other parts (its forms, its tables): the page's 3D view is not
    loaded (every ``/viser/`` request is answered 204, so its iframe stays empty). Headless
    Chromium draws the view with software WebGL and keeps drawing it: on a two-core machine
    that takes the CPU the page's own clicks and the other test worker need (saving a robot's
    thresholds: 54-61 s with the view, 10 s without, measured). The view itself is tested in
    tests/dashboard/test_viewer*.py, and with its page in test_pages.py."""
    page.route("**/viser/**", lambda route: route.fulfill(status=204, body=""))


def shot(page: Any, name: str) -> Path:
    """A picture of the page as a person sees it: every 3D view on it has drawn its scene
    (``settle_views``), viser's software-WebGL notice is gone (the view hides it:
    ``software_webgl_notice_gone``), and no other notice is up (one would be news the picture
    must not hide: the test fails instead)."""
    IMG_DIR.mkdir(parents=True, exist_ok=True)
    path = IMG_DIR / f"{name}.png"
    scroll = page.evaluate("[window.scrollX, window.scrollY]")
    frames = viewer_frames(page)  # before anything scrolls
    settle_views(page, frames)
    for frame in frames:
        software_webgl_notice_gone(frame)
        notices = frame.locator(NOTICE)
        shown = [notices.nth(i).inner_text() for i in range(notices.count())]
        assert not [n for n in shown if n.strip()], (name, frame.url, shown)
    # a canvas screenshot or a click scrolls its element into view: back to where the test was
    page.evaluate("([x, y]) => window.scrollTo(x, y)", scroll)
    page.screenshot(path=str(path))
    return path


NOTICE = ".mantine-Notification-root"
SOFTWARE_NOTICE = "Software WebGL rendering detected"


# viser's own test (viser/client/src/BrowserWarning.tsx): the notice is shown when the WebGL
# renderer's name says software; the same test here says whether this browser gets it
def uses_software_webgl(frame: Any) -> bool:
    """Whether this browser's WebGL renderer is one viser calls software (its notice then
    shows when a view mounts)."""
    return bool(frame.evaluate(_SOFTWARE_WEBGL_JS))


_SOFTWARE_WEBGL_JS = """() => {
  const gl = document.createElement('canvas').getContext('webgl2')
          || document.createElement('canvas').getContext('webgl');
  const info = gl && gl.getExtension('WEBGL_debug_renderer_info');
  const name = info ? String(gl.getParameter(info.UNMASKED_RENDERER_WEBGL)).toLowerCase() : '';
  return ['swiftshader', 'llvmpipe', 'softpipe', 'software'].some((s) => name.includes(s));
}"""
_VIEW_URL = re.compile(r"/viser/view/([^/]+)/([^/]+)/(embed|full)/")


def viewer_frames(page: Any) -> list[Any]:
    """The 3D views in the picture: the page itself when it is one, else its viewer iframes
    inside the viewport (a lazy iframe below the fold is not in the picture, nor loaded),
    each once it has reached its view (``/viser/?robot_id=..`` redirects there)."""
    if _VIEW_URL.search(page.url):
        return [page.main_frame]
    size = page.viewport_size
    frames = []
    for element in page.locator("iframe.viewer").element_handles():
        box = element.bounding_box()
        if box is None or not (
            box["x"] < size["width"]
            and box["x"] + box["width"] > 0
            and box["y"] < size["height"]
            and box["y"] + box["height"] > 0
        ):
            continue
        frame = element.content_frame()
        frame.wait_for_url(_VIEW_URL)
        frames.append(frame)
    return frames


def software_webgl_notice_gone(frame: Any) -> None:
    """Wait until viser's "Software WebGL rendering detected" notice is not up: the 3D view
    hides it once it has drawn (app/viewer/view.py), so it never covers the scene. Headless
    chromium has no GPU here: WebGL is SwiftShader with any launch flags (``--disable-gpu``,
    ``--use-angle=swiftshader --enable-unsafe-swiftshader``, ``--use-gl=angle
    --ignore-gpu-blocklist`` all report "ANGLE (Google, Vulkan 1.3.0 (SwiftShader Device
    ...))"), so viser shows the notice (without a timeout) when the page mounts; with a GPU
    there is none. The test fails if it stays."""
    notice = frame.locator(NOTICE).filter(has_text=SOFTWARE_NOTICE)
    deadline = time.monotonic() + 120.0
    while notice.count() and time.monotonic() < deadline:
        frame.page.wait_for_timeout(200)  # the closing animation, then it is detached
    assert notice.count() == 0, f"the software-WebGL notice still covers {frame.url}"


def settle_views(page: Any, frames: list[Any]) -> None:
    """Until each of the page's 3D views ``frames`` has drawn its scene: its robot's view has
    nodes in the viewer's own list (GET /api/v1/viewer/scene, this browser's login) and its
    canvas shows the same picture twice running (the renderer has drawn what it was sent)."""
    for frame in frames:
        robot, _, mode = _VIEW_URL.search(frame.url).groups()  # type: ignore[union-attr]
        frame.get_by_text("MultiCal").first.wait_for()  # our panel: the view is connected
        _wait_for_scene(page, int(robot) if robot.isdigit() else None, mode == "embed")
        canvas = frame.locator("canvas").first
        canvas.wait_for()
        deadline = time.monotonic() + 300.0
        before = canvas.screenshot()
        while True:
            page.wait_for_timeout(500)  # the interval between two looks, not a synchronisation
            now = canvas.screenshot()
            if now == before:
                break
            if time.monotonic() > deadline:
                raise AssertionError(f"the 3D view at {frame.url} never stopped changing")
            before = now


def _wait_for_scene(
    page: Any, robot_id: int | None, embedded: bool | None, timeout_s: float = 300.0
) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r = page.request.get("/api/v1/viewer/scene")
        views = r.json().get("clients", []) if r.ok else []
        if any(
            v["nodes"]
            and (robot_id is None or v["robot_id"] == robot_id)
            and (embedded is None or v["embedded"] == embedded)
            for v in views
        ):
            return
        page.wait_for_timeout(1000)
    raise AssertionError(f"the 3D view of robot {robot_id} drew nothing in {timeout_s} s")


def settle_viewer(page: Any, robot_id: int, timeout_s: float = 300.0) -> None:
    """Until the page's embedded 3D view of ``robot_id`` has drawn its scene (the viewer lists
    it with its nodes, GET /api/v1/viewer/scene, this browser's login); ``shot`` then waits
    for its pixels too."""
    _wait_for_scene(page, robot_id, None, timeout_s)
