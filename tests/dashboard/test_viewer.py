"""The 3D view through the app's proxy: drawn (pixels), the scene it shows (the viewer's JSON
scene summary), nothing of it without a login (page, data, WebSocket), nothing from the
viewer process's own port without the proxy's key, and an open view closed when its login
ends. Its panel, embedded and per browser: test_viewer_panel.py."""

from __future__ import annotations

import asyncio
import io
import re
import subprocess
import sys
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import viser
from PIL import Image
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

from app.viewer.access import KEY_HEADER
from app.viewer.colours import STOPS
from app.viewer.draw import COLOR_POSITION
from multical.simulate.session import default_T_base_W
from tests.support.aio import run_async
from tests.support.api import logged_in
from tests.support.dashboard import (
    ADMIN,
    FIXTURE_MM,
    NOTICE,
    PASSWORD,
    Fleet,
    login,
    settle_views,
    shot,
    uses_software_webgl,
    viewer_frames,
)
from tests.support.gateway import Gateway
from tests.support.liveserver import LiveServer, free_port
from tests.support.viewer import SLOW_MS, open_view, view_of
from tests.support.waits import wait_until

pytestmark = pytest.mark.browser
SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture
def page(page: Any) -> Any:
    page.set_default_timeout(SLOW_MS)
    return page


def _nodes(view: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {n["name"]: n for n in view["nodes"]}


def _drawn_fraction(png: bytes) -> tuple[float, float]:
    """(fraction of pixels away from the background colour, grey-level std) of a screenshot."""
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)
    background = np.median(img.reshape(-1, 3), axis=0)
    away = np.abs(img - background).sum(axis=2) > 40
    return float(away.mean()), float(img.mean(axis=2).std())


def test_the_3d_view_draws_the_scene(page: Any, fleet: Fleet) -> None:
    rid, sid = fleet.robots["cell-1"], fleet.sessions["calibration"]
    login(page, next_path="/")
    open_view(page, f"/viser/?robot_id={rid}&session_id={sid}")
    assert re.search(rf"/viser/view/{rid}/{sid}/full/(\?|$)", page.url), page.url
    page.locator("canvas").first.wait_for()
    # the scene arrives over the proxied WebSocket; the GUI shows our legend once connected
    page.get_by_text("Error map").first.wait_for()
    page.wait_for_timeout(1500)  # let a few frames render (the pixels, not a synchronisation)
    png = page.locator("canvas").first.screenshot()
    away, std = _drawn_fraction(png)
    assert away > 0.02 and std > 5.0, (away, std)
    # the labels' leader lines are lines: drawn 1 m thick (viser's thickness is in world
    # units) they covered 13 % of the old docs/img/viewer.png in the fixture's grey
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)
    assert (np.abs(img - np.array(COLOR_POSITION)).sum(axis=2) < 30).mean() < 0.02
    shot(page, "viewer")

    view = view_of(fleet, rid, session_id=sid)
    nodes = _nodes(view)
    assert (view["calibrated"], view["embedded"]) == (True, False)
    n = fleet.n_readings["calibration"]
    for cloud in ("/clouds/measured", "/clouds/nominal", "/clouds/calibrated"):
        assert nodes[cloud]["points"] == n, cloud
    assert {f"/fixture/label_{j}" for j in range(1, 6)} <= set(nodes)
    assert [nodes[f"/fixture/label_{j}"]["text"] for j in range(1, 6)] == [
        "P1 home", "P2", "P3", "P4", "P5"
    ]  # fmt: skip
    assert {"/fixture/plate", "/fixture/device", "/robot/ball"} <= set(nodes)
    assert sum(1 for name in nodes if name.startswith("/robot/link_")) >= 4
    # not a recalibration's session: the robot page's quantity, on the robot's levels
    assert view["error_quantity"].startswith("robot drift")
    if "no check evaluated yet" in view["error_quantity"]:
        assert nodes["/errors/points"]["points"] == 0
    with fleet.client() as c:
        robot = c.get(f"/api/v1/robots/{rid}").json()
    assert (view["error_warning_mm"], view["error_alarm_mm"]) == (
        robot["warning_level_mm"],
        robot["alarm_level_mm"],
    )


def test_the_error_map_with_its_legend_and_no_notice_over_it(page: Any, fleet: Fleet) -> None:
    """The calibrated robot's view: the active version's error map over the work volume with
    its colour bar in mm, the panel's table with the same numbers as the scene summary, and
    nothing over the scene (viser's software-WebGL notice, shown on this GPU-less machine,
    hidden by the view)."""
    rid, sid = fleet.robots["cell-1"], fleet.sessions["calibration"]
    login(page, next_path="/")
    open_view(page, f"/viser/?robot_id={rid}&session_id={sid}")
    page.get_by_text("Colour scale, mm").first.wait_for()
    view = view_of(fleet, rid, session_id=sid, embedded=False)
    nodes = _nodes(view)
    em = view["error_map"]
    # the robot's active version (later tests of the module may have activated others:
    # the slow recalibration test runs before this one in `make screenshots`)
    with fleet.client() as c:
        versions = c.get(f"/api/v1/robots/{rid}/parameter-versions").json()["items"]
    active = next(v for v in versions if v["status"] == "active")
    assert (em["version_id"], em["version"]) == (active["id"], active["version"])
    assert nodes["/error_map/grid"]["points"] == em["points"] and 100 <= em["points"] <= 400
    bar = nodes["/legend/bar"]
    assert bar["max_mm"] == view["colour_scale"]["max_mm"] >= em["max_mm"]
    assert {n["text"] for n in view["nodes"] if n["kind"] == "legend_label"} >= {
        "TCP error, mm",
        f"{bar['max_mm']:g} mm",
    }
    # the panel's table: the summary's numbers, mm, to the micrometre
    numbers = {n["what"]: n["mm"] for n in view["numbers"]}
    label = f"error map v{em['version']} vs nominal: max"  # the active version's
    assert numbers[label] == pytest.approx(em["max_mm"])
    row = page.get_by_role("row").filter(has_text=label)
    assert row.inner_text().split()[-1] == f"{em['max_mm']:.3f}"
    # no notice over the scene, though this browser renders in software
    settle_views(page, viewer_frames(page))
    if uses_software_webgl(page.main_frame):
        assert page.locator(NOTICE).count() == 0
    png = shot(page, "viewer-error-map").read_bytes()
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)
    # the map's colours are on the screen (the grid and the bar), not only the robot's
    near = [(np.abs(img - c).sum(axis=2) < 40).mean() for c in STOPS[1:]]
    assert sum(near) > 0.002, near


def _project(
    points_m: np.ndarray, width: float, height: float, camera: dict[str, Any]
) -> np.ndarray:
    """Screen pixels (n, 2) of world points (n, 3) at the view's default camera (the position
    and look-at its scene summary reports, +z up, viser's 75 degree vertical field of view)."""
    eye, target = np.array(camera["position_m"]), np.array(camera["look_at_m"])
    up = np.eye(3)[2]
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, up) / np.linalg.norm(np.cross(forward, up))
    true_up = np.cross(right, forward)
    rel = points_m - eye
    x, y, z = rel @ right, rel @ true_up, rel @ forward
    f = 1.0 / np.tan(np.deg2rad(75.0) / 2)
    ndc = np.stack([f * x / z / (width / height), f * y / z], axis=1)
    return np.stack([(ndc[:, 0] + 1) / 2 * width, (1 - ndc[:, 1]) / 2 * height], axis=1)


def _label_boxes(view: dict[str, Any], width: float, height: float) -> dict[str, np.ndarray]:
    """Each label's screen box (x0, y0, x1, y1) in CSS px: viser draws screen-mode labels
    with a 12 px em; a box of 0.62 em per character plus 0.5 em padding, 1.6 em tall,
    anchored at its bottom centre, is larger than the text drawn."""
    labels = [n for n in view["nodes"] if n["kind"] == "label"]
    centres = _project(np.array([n["position_m"] for n in labels]), width, height, view["camera"])
    boxes = {}
    for n, (x, y) in zip(labels, centres, strict=True):
        w, h = 12 * (0.62 * len(n["text"]) + 0.5), 12 * 1.6
        boxes[n["text"]] = np.array([x - w / 2, y - h, x + w / 2, y])
    return boxes


def _overlaps(boxes: dict[str, np.ndarray]) -> list[tuple[str, str]]:
    names = sorted(boxes)
    return [
        (a, b)
        for i, a in enumerate(names)
        for b in names[i + 1 :]
        if boxes[a][0] < boxes[b][2]
        and boxes[b][0] < boxes[a][2]
        and boxes[a][1] < boxes[b][3]
        and boxes[b][1] < boxes[a][3]
    ]


def test_labels_do_not_overlap_at_the_default_camera(page: Any, fleet: Fleet) -> None:
    rid = fleet.robots["cell-1"]
    login(page, next_path=f"/robots/{rid}")
    frame = page.frame_locator("iframe.viewer")
    frame.locator("canvas").first.wait_for()
    embedded = page.locator("iframe.viewer").bounding_box()
    view = view_of(fleet, rid, embedded=True)
    open_view(page, f"/viser/?robot_id={rid}")
    alone = page.locator("canvas").first
    alone.wait_for()
    full = alone.bounding_box()
    for size in (embedded, full):
        boxes = _label_boxes(view, size["width"], size["height"])
        assert len(boxes) == 5 and not _overlaps(boxes), (size, boxes)
    # the check itself finds the overlap the issue saw: the old layout, a long device label
    # 0.1 m above position 1 and the position labels 0.06 m above theirs
    # at the server's fixed camera of that time (the view now frames the fixture closer)
    old_camera = {"position_m": [1.6, -1.5, 1.2], "look_at_m": [0.35, 0.0, 0.35]}
    old = dict(view, nodes=[dict(n) for n in view["nodes"]], camera=old_camera)
    for n in old["nodes"]:
        if n["kind"] == "label":
            j = int(n["name"].rsplit("_", 1)[1])
            n["text"] = "device (home, position 1)" if j == 1 else f"position {j}"
            lift = np.array([0.0, 0.0, 0.1 if j == 1 else 0.06])
            n["position_m"] = (np.array(n["datum_m"]) + lift).tolist()
    assert _overlaps(_label_boxes(old, full["width"], full["height"]))


def test_no_page_no_data_no_scene_without_login(page: Any, live: LiveServer) -> None:
    r = httpx.get(live.url + "/viser/", timeout=10)
    assert r.status_code == 401 and b"<canvas" not in r.content and len(r.content) < 1000
    for view in ("/viser/view/any/latest/full/", "/viser/view/any/latest/full/program/1/"):
        assert httpx.get(live.url + view, timeout=10).status_code == 401, view
    assert httpx.get(live.url + "/viser/?program_id=1", timeout=10).status_code == 401
    assert httpx.get(live.url + "/api/v1/viewer/scene", timeout=10).status_code == 401
    page.goto("/viser/")
    assert "/login" in page.url
    # the WebSocket upgrade is refused, from the browser and from a bare client
    opened = page.evaluate(
        """(protocol) => new Promise((resolve) => {
             const ws = new WebSocket(location.origin.replace('http', 'ws') +
                                      '/viser/view/any/latest/full', [protocol]);
             ws.onopen = () => resolve('open');
             ws.onclose = (e) => resolve('closed ' + e.code);
             ws.onerror = () => {};
           })""",
        SUBPROTOCOL,
    )
    assert opened.startswith("closed"), opened

    async def bare(path: str) -> str:
        try:
            async with connect(live.url.replace("http", "ws") + path) as ws:
                await ws.recv()
        except InvalidStatus as exc:
            return f"refused {exc.response.status_code}"
        return "accepted"

    for path in ("/viser", "/viser/view/any/latest/full", "/viser/view/1/latest/full/program/1"):
        assert run_async(bare(path)) == "refused 403", path


def _cookie(c: httpx.Client) -> str:
    return "; ".join(f"{k}={v}" for k, v in c.cookies.items())


async def _open(url: str, cookie: str, **headers: str) -> ClientConnection:
    return await connect(
        url,
        subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
        additional_headers={"Cookie": cookie, **headers},
        max_size=None,
    )


async def _closed_code(ws: ClientConnection) -> int | None:
    """Read until the server closes; its close code (the timeout only bounds a failure)."""
    try:
        while True:
            await asyncio.wait_for(ws.recv(), timeout=60)
    except ConnectionClosed as closed:
        return closed.rcvd.code if closed.rcvd is not None else None


def _ends_the_view(live: LiveServer, c: httpx.Client, end: Callable[[], httpx.Response]) -> int:
    """Open a view with c's login, check it streams, ``end`` the login, return the close code."""

    async def scenario() -> int | None:
        ws = await _open(live.url.replace("http", "ws") + "/viser/view/any/latest/full", _cookie(c))
        first = await asyncio.wait_for(ws.recv(), timeout=30)
        assert len(first) > 100
        r = await asyncio.to_thread(end)
        assert r.is_success, r.text
        return await _closed_code(ws)

    return int(run_async(scenario()) or 0)


def test_logging_out_closes_the_open_view(live: LiveServer, fleet: Fleet) -> None:
    c = logged_in(live.url, ADMIN, PASSWORD, timeout_s=30)
    assert _ends_the_view(live, c, lambda: c.post("/api/v1/auth/logout")) == 4401


def test_deactivating_the_user_closes_the_open_view(live: LiveServer, fleet: Fleet) -> None:
    name, password = "victor-viewer", "a-long-viewer-password-7"
    with fleet.client() as admin:
        r = admin.post(
            "/api/v1/users", json={"username": name, "password": password, "role": "viewer"}
        )
        assert r.status_code == 201, r.text
        user_id = r.json()["id"]
        c = logged_in(live.url, name, password, timeout_s=30)
        code = _ends_the_view(
            live, c, lambda: admin.patch(f"/api/v1/users/{user_id}", json={"is_active": False})
        )
    assert code == 4401


def _viewer_url(live: LiveServer) -> str:
    found = re.findall(r"multical: viewer on (http://127\.0\.0\.1:\d+)", live.log.read_text())
    assert found, live.tail()
    return found[-1]


def test_the_viewer_port_serves_nothing_without_the_proxy(live: LiveServer, fleet: Fleet) -> None:
    """The back door: the viewer child's own port, from another process on this host."""
    base = _viewer_url(live)
    page = httpx.get(base + "/", timeout=10)
    assert page.status_code == 403 and b"<canvas" not in page.content and len(page.content) < 200
    assert httpx.get(base + "/_multical/scene", timeout=10).status_code == 403
    assert httpx.get(base + "/_multical/healthz", timeout=10).text == "ok\n"  # no data
    cookie = _cookie(
        logged_in(live.url, ADMIN, PASSWORD, timeout_s=30)
    )  # a live login is not enough without the proxy's key

    async def direct() -> str:
        try:
            ws = await _open(base.replace("http", "ws") + "/view/any/latest/full", cookie)
        except InvalidStatus as exc:
            return f"refused {exc.response.status_code}"
        await ws.close()
        return "accepted"

    assert run_async(direct()) == "refused 403"


@pytest.fixture
def viewer_process(live: LiveServer, tmp_path: Path) -> Iterator[tuple[str, str]]:
    """``multical viewer`` on its own (a plant's viewer service) on the live server's
    database, with a key of the test's: (its URL, the key)."""
    key, port = "a-viewer-key-of-this-test-0123456789", free_port()
    env = dict(live.env, MULTICAL_VIEWER_SECRET=key)
    log = open(tmp_path / "viewer.log", "wb")  # noqa: SIM115
    proc = subprocess.Popen(
        [sys.executable, "-m", "multical.cli", "viewer", "--port", str(port)],
        env=env, stdout=log, stderr=subprocess.STDOUT,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"

    def up() -> bool:
        assert proc.poll() is None, (tmp_path / "viewer.log").read_text()
        try:
            return httpx.get(url + "/_multical/healthz", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    try:
        wait_until(up, "multical viewer to listen", timeout_s=120, every_s=0.2)
        yield url, key
    finally:
        proc.terminate()
        proc.wait(30)
        log.close()


def test_the_viewer_process_refuses_an_unauthenticated_websocket(
    live: LiveServer, fleet: Fleet, viewer_process: tuple[str, str]
) -> None:
    url, key = viewer_process
    ws_url = url.replace("http", "ws") + "/view/any/latest/full"
    good = _cookie(logged_in(live.url, ADMIN, PASSWORD, timeout_s=30))
    ended = logged_in(live.url, ADMIN, PASSWORD, timeout_s=30)
    stale = _cookie(ended)
    assert ended.post("/api/v1/auth/logout").status_code == 204

    async def attempt(cookie: str, **headers: str) -> str:
        try:
            ws = await _open(ws_url, cookie, **headers)
        except InvalidStatus as exc:
            return f"refused {exc.response.status_code}"
        first = await asyncio.wait_for(ws.recv(), timeout=30)
        await ws.close()
        return f"accepted {len(first) > 100}"

    assert run_async(attempt(good)) == "refused 403"  # no key
    assert run_async(attempt(good, **{KEY_HEADER: "not-the-key"})) == "refused 403"
    assert run_async(attempt("", **{KEY_HEADER: key})) == "refused 401"  # no login
    assert run_async(attempt("multical_session=mcs_forged", **{KEY_HEADER: key})) == "refused 401"
    assert run_async(attempt(stale, **{KEY_HEADER: key})) == "refused 401"  # logged out
    assert run_async(attempt(good, **{KEY_HEADER: key})) == "accepted True"


def test_a_logged_in_websocket_gets_the_scene(live: LiveServer, fleet: Fleet) -> None:
    """The same bare client with a login cookie is proxied through to the viewer."""
    cookie = _cookie(logged_in(live.url, ADMIN, PASSWORD, timeout_s=30))

    async def talk() -> int:
        ws = await _open(live.url.replace("http", "ws") + "/viser", cookie)
        first = await asyncio.wait_for(ws.recv(), timeout=20)
        await ws.close()
        return len(first)

    assert run_async(talk()) > 100


def _mounted_after(done: int, r: dict[str, Any]) -> bool:
    """The recalibration counts more than ``done`` positions and waits for the next step (a
    mount once the cell is stopped for it)."""
    if r["state"] == "awaiting_mount" and r["mount_waiting"]:
        return False
    return r["progress"]["positions_done"] > done and r["state"] in (
        "awaiting_mount",
        "awaiting_approval",
    )


def _recal(
    c: httpx.Client, recal_id: int, done: Callable[[dict[str, Any]], bool]
) -> dict[str, Any]:
    def probe() -> dict[str, Any] | None:
        r = c.get(f"/api/v1/recalibrations/{recal_id}").json()
        assert r["state"] not in ("failed", "cancelled", "rejected"), r
        return dict(r) if done(r) else None

    return dict(wait_until(probe, f"recalibration {recal_id}", timeout_s=600, every_s=0.2))


@pytest.mark.slow
def test_a_recalibration_in_the_job_page(page: Any, live: LiveServer, fleet: Fleet) -> None:
    """The embedded view of a job page follows it in place: the position to mount next is
    highlighted at every step, and once validated the error map is the page's own numbers
    (the candidate's errors after calibration) on the robot's levels."""
    rid, cid = fleet.robots["cell-2"], fleet.cells["cell-2"]
    with fleet.client() as c:
        # a never-calibrated robot: the planner needs the fixture's installed pose
        T = default_T_base_W()
        fixture = c.post(
            "/api/v1/fixtures",
            json={
                "cell_id": cid, "positions_mm": FIXTURE_MM, "home_position": 1,
                "base_origin_mm": T[:3, 3].tolist(),
                "base_yaw_deg": float(np.degrees(np.arctan2(T[1, 0], T[0, 0]))),
                "reason": "the installed pose, for the planner",  # replaces one: audited
            },
        )  # fmt: skip
        assert fixture.status_code == 201, fixture.text
        token = c.post(f"/api/v1/cells/{cid}/gateway-tokens", json={"name": "viewer-gate"})
        gateway = Gateway(live.url, token.json()["token"], seed=5)
        gateway.start()
        recal = c.post("/api/v1/recalibrations", json={"robot_id": rid, "n_configurations": 20})
        assert recal.status_code == 201, recal.text
        rec_id = recal.json()["id"]
        try:
            r = _recal(
                c, rec_id, lambda r: r["state"] == "awaiting_mount" and not r["mount_waiting"]
            )
            sid = r["session_id"]
            login(page, next_path=f"/jobs/{rec_id}")
            page.frame_locator("iframe.viewer").locator("canvas").first.wait_for()
            page.evaluate("window.viewerFrame = document.querySelector('iframe.viewer')")
            # the robot alone: its newest session with readings, not the recalibration's
            # newer, still empty one
            alone = page.context.new_page()
            alone.set_default_timeout(SLOW_MS)
            open_view(alone, f"/viser/?robot_id={rid}")
            assert view_of(fleet, rid, embedded=False)["session_id"] is None
            alone.close()
            for _ in range(5):
                position = r["current_position"]
                view = view_of(fleet, rid, session_id=sid, next_position=position)
                nodes = _nodes(view)
                assert nodes[f"/fixture/position_{position}"]["highlighted"] is True
                assert nodes[f"/fixture/label_{position}"]["text"].endswith(" next")
                assert f"Mount next: P{position}" in view["legend"]
                done = r["progress"]["positions_done"]
                c.post(
                    f"/api/v1/recalibrations/{rec_id}/confirm-mount", json={"position": position}
                )
                r = _recal(c, rec_id, partial(_mounted_after, done))
            r = _recal(c, rec_id, lambda r: r["state"] == "awaiting_approval")
            errors = r["validation"]["errors_after_mm"]
            quantity = (
                f"absolute TCP error of the candidate parameters at the {len(errors)} "
                f"validation targets of recalibration {rec_id} (the job page's errors after "
                "calibration)"
            )  # the view redraws itself once the validation is in
            view = view_of(fleet, rid, session_id=sid, next_position=None, error_quantity=quantity)
            assert view["error_max_mm"] == pytest.approx(max(errors), abs=1e-9)
            assert _nodes(view)["/errors/points"]["points"] == len(errors)
            robot = c.get(f"/api/v1/robots/{rid}").json()
            assert (view["error_warning_mm"], view["error_alarm_mm"]) == (
                robot["warning_level_mm"], robot["alarm_level_mm"],
            )  # fmt: skip
            # the page updated around it; the embedded view is the element it was
            assert page.evaluate("document.querySelector('iframe.viewer') === window.viewerFrame")
        finally:
            c.post(f"/api/v1/recalibrations/{rec_id}/cancel", json={"reason": "test over"})
            gateway.halt()
