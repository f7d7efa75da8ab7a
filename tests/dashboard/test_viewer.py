"""The 3D view through the app's proxy: drawn (pixels), the right scene (the app's JSON scene
summary), and nothing of it without a login (page, data, WebSocket)."""

from __future__ import annotations

import asyncio
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import httpx
import numpy as np
import pytest
from dashhelp import Fleet, login, shot
from liveserver import LiveServer

pytestmark = pytest.mark.browser


def _run(coro: Any) -> Any:
    """asyncio.run in its own thread (Playwright's sync API holds this thread's loop)."""
    with ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, coro).result()


def _nodes(fleet: Fleet) -> dict[str, dict[str, Any]]:
    with fleet.client() as c:
        scene = c.get("/api/v1/viewer/scene").json()
    return {n["name"]: n for n in scene["nodes"]} | {"_scene": scene}


def _drawn_fraction(png: bytes) -> tuple[float, float]:
    """(fraction of pixels away from the background colour, grey-level std) of a screenshot."""
    import io

    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)
    background = np.median(img.reshape(-1, 3), axis=0)
    away = np.abs(img - background).sum(axis=2) > 40
    return float(away.mean()), float(img.mean(axis=2).std())


def test_the_3d_view_draws_the_scene(page: Any, fleet: Fleet) -> None:
    rid, sid = fleet.robots["cell-1"], fleet.sessions["calibration"]
    login(page, next_path="/")
    page.goto(f"/viser/?robot_id={rid}&session_id={sid}")
    page.locator("canvas").first.wait_for(timeout=30_000)
    # the scene arrives over the proxied WebSocket; the GUI shows our legend once connected
    page.get_by_text("Error map").first.wait_for(timeout=30_000)
    page.wait_for_timeout(1500)  # let a few frames render
    png = page.locator("canvas").first.screenshot()
    away, std = _drawn_fraction(png)
    assert away > 0.02 and std > 5.0, (away, std)
    shot(page, "viewer")

    nodes = _nodes(fleet)
    scene = nodes.pop("_scene")
    assert (scene["robot_id"], scene["session_id"], scene["calibrated"]) == (rid, sid, True)
    n = fleet.n_readings["calibration"]
    for cloud in ("/clouds/measured", "/clouds/nominal", "/clouds/calibrated"):
        assert nodes[cloud]["points"] == n, cloud
    # the error map: every reading of the robot's check and validation sessions
    with fleet.client() as c:
        n_check = sum(
            s["n_readings"]
            for kind in ("check", "validation")
            for s in c.get(f"/api/v1/sessions?robot_id={rid}&kind={kind}&limit=500").json()["items"]
        )
    assert n_check >= fleet.n_readings["check"]
    assert nodes["/errors/points"]["points"] == n_check
    assert nodes["/errors/vectors"]["points"] == n_check
    assert {f"/fixture/position_{j}/label" for j in range(1, 6)} <= set(nodes)
    assert {"/fixture/plate", "/fixture/device", "/robot/ball"} <= set(nodes)
    assert sum(1 for name in nodes if name.startswith("/robot/link_")) >= 4


def test_the_robot_page_embeds_the_view(page: Any, fleet: Fleet) -> None:
    rid = fleet.robots["cell-2"]
    login(page, next_path=f"/robots/{rid}")
    frame = page.frame_locator("iframe.viewer")
    frame.locator("canvas").first.wait_for(timeout=30_000)
    frame.get_by_text("Error map").first.wait_for(timeout=30_000)
    scene = _nodes(fleet).pop("_scene")
    assert scene["robot_id"] == rid and scene["calibrated"] is False


def test_no_page_no_data_no_scene_without_login(page: Any, live: LiveServer) -> None:
    r = httpx.get(live.url + "/viser/", timeout=10)
    assert r.status_code == 401 and b"<canvas" not in r.content and len(r.content) < 1000
    assert httpx.get(live.url + "/api/v1/viewer/scene", timeout=10).status_code == 401
    page.goto("/viser/")
    assert "/login" in page.url
    # the WebSocket upgrade is refused, from the browser and from a bare client
    opened = page.evaluate(
        """() => new Promise((resolve) => {
             const ws = new WebSocket(location.origin.replace('http', 'ws') + '/viser',
                                      ['viser-v1.1.1']);
             ws.onopen = () => resolve('open');
             ws.onclose = (e) => resolve('closed ' + e.code);
             ws.onerror = () => {};
           })"""
    )
    assert opened.startswith("closed"), opened

    async def bare() -> str:
        from websockets.asyncio.client import connect
        from websockets.exceptions import InvalidStatus

        try:
            async with connect(live.url.replace("http", "ws") + "/viser") as ws:
                await ws.recv()
        except InvalidStatus as exc:
            return f"refused {exc.response.status_code}"
        return "accepted"

    assert _run(bare()) == "refused 403"


def test_a_logged_in_websocket_gets_the_scene(page: Any, fleet: Fleet, live: LiveServer) -> None:
    """The same bare client with a login cookie is proxied through to viser."""
    with httpx.Client(base_url=live.url) as c:
        from dashhelp import ADMIN, PASSWORD

        c.post("/api/v1/auth/login", json={"username": ADMIN, "password": PASSWORD})
        cookie = "; ".join(f"{k}={v}" for k, v in c.cookies.items())

    async def talk() -> int:
        import viser
        from websockets.asyncio.client import connect

        async with connect(
            live.url.replace("http", "ws") + "/viser",
            subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
            additional_headers={"Cookie": cookie},
            max_size=None,
        ) as ws:
            first = await asyncio.wait_for(ws.recv(), timeout=20)
            return len(first)

    assert _run(talk()) > 100
