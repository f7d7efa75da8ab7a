"""``multical viewer``: the viser server in a process of its own, reachable only through the
API's authenticated proxy.

- Every HTTP request and WebSocket handshake must carry the key (:mod:`app.viewer.access`);
  the WebSocket also a live login session (the browser's cookie, forwarded by the proxy).
  viser offers no hook into its handshake, so the ``websockets`` server it starts is given a
  ``process_request`` of ours in front of viser's own (:func:`_guarded_serve`; viser 1.1.1).
- Each connection keeps who opened it; every ``viewer_recheck_s`` the watcher re-checks each
  open connection's login session (logged out, revoked, expired, user deactivated or
  changed: closed with code 4401) and redraws a view whose data changed.
- Each browser gets its own view (:class:`app.viewer.view.ClientView`), listed only while
  viser lists its client (:meth:`ViewerProcess._register`; the watcher drops any other).
- ``/_multical/healthz`` answers without the key (no data); ``/_multical/scene?user_id=N`` lists
  that user's views (the API's GET /api/v1/viewer/scene); the proxy never forwards a
  browser's request for a ``_multical/`` path.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from http import HTTPStatus
from typing import Any
from urllib.parse import parse_qs, urlsplit

import viser
import websockets.asyncio.server
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from app.dashboard.auth import SESSION_COOKIE, cookie_user
from app.db import Database, make_engine
from app.settings import Settings
from app.viewer import labels
from app.viewer.access import KEY_HEADER, cookie_value, key_ok, parse_view, viewer_key
from app.viewer.view import ClientView, Viewer

log = logging.getLogger("multical.viewer")
WS_LOGIN_ENDED = 4401
ProcessRequest = Callable[[Any, Request], Any]


@contextlib.contextmanager
def _guarded_serve(guard: Callable[[ProcessRequest | None], ProcessRequest]) -> Iterator[None]:
    """While viser starts its server: ``websockets.asyncio.server.serve`` wrapped so that
    ``guard(viser's process_request)`` answers every request first. Used in the viewer
    process only, where that server is the only one."""
    original = websockets.asyncio.server.serve

    def serve(handler: Any, *args: Any, process_request: Any = None, **kwargs: Any) -> Any:
        return original(handler, *args, process_request=guard(process_request), **kwargs)

    websockets.asyncio.server.serve = serve  # type: ignore[assignment,misc]
    try:
        yield
    finally:
        websockets.asyncio.server.serve = original  # type: ignore[misc]


def _json(status: HTTPStatus, body: Any) -> Response:
    payload = json.dumps(body).encode()
    headers = Headers({"Content-Type": "application/json", "Content-Length": str(len(payload))})
    return Response(status.value, status.phrase, headers, payload)


def _text(status: HTTPStatus, text: str) -> Response:
    payload = text.encode()
    headers = Headers({"Content-Type": "text/plain", "Content-Length": str(len(payload))})
    return Response(status.value, status.phrase, headers, payload)


class ViewerProcess:
    def __init__(self, settings: Settings, database: Database, *, host: str, port: int) -> None:
        self._database, self._key = database, viewer_key(settings)
        self._recheck_s = settings.viewer_recheck_s
        self._views: dict[int, ClientView] = {}
        self._views_lock = threading.Lock()
        with _guarded_serve(self._guard):
            self.server = viser.ViserServer(host=host, port=port, label="MultiCal", verbose=False)
        self.server.scene.set_up_direction("+z")
        # no shadows: they say nothing about accuracy, and on a panel PC without a GPU (software
        # WebGL) their extra pass is a seventh of the view's rendering time
        self.server.scene.configure_default_lights(True, cast_shadow=False)
        # a TX90 cell spans about 1.5 m: look at the workspace from front-right (the labels'
        # layout assumes this camera)
        self.server.initial_camera.position = labels.CAMERA_POSITION_M
        self.server.initial_camera.look_at = labels.CAMERA_LOOK_AT_M
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        self._stop = threading.Event()
        self._watcher = threading.Thread(target=self._watch, name="viewer-watch", daemon=True)
        self._watcher.start()

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    # --- the handshake -----------------------------------------------------------------

    def _guard(self, viser_request: ProcessRequest | None) -> ProcessRequest:
        def check(connection: Any, request: Request) -> Any:
            url = urlsplit(request.path)
            if url.path == "/_multical/healthz":
                return _text(HTTPStatus.OK, "ok\n")
            if not key_ok(request.headers.get(KEY_HEADER), self._key):
                return _text(HTTPStatus.FORBIDDEN, f"only through the proxy ({KEY_HEADER})\n")
            if url.path == "/_multical/scene":
                user = parse_qs(url.query).get("user_id", [""])[0]
                if not (user.isascii() and user.isdigit()):  # only one user's views, ever
                    return _text(HTTPStatus.BAD_REQUEST, "user_id: the user whose views\n")
                return _json(HTTPStatus.OK, self.summaries(int(user)))
            if request.headers.get("Upgrade", "").lower() == "websocket":
                return self._admit(connection, request, url.path)
            return viser_request(connection, request) if viser_request is not None else None

        return check

    def _admit(self, connection: Any, request: Request, path: str) -> Response | None:
        """Accept the WebSocket (None) for a live login session; remember who it is."""
        parsed = parse_view(path.lstrip("/"))
        if parsed is None:
            return _text(HTTPStatus.NOT_FOUND, "open /view/ROBOT/SESSION/MODE\n")
        cookie = cookie_value(request.headers.get("Cookie"), SESSION_COOKIE)
        with self._database.session(write=False) as db:
            user = cookie_user(db, cookie)
            user_id = user.id if user is not None else None
        if user_id is None or cookie is None:
            return _text(HTTPStatus.UNAUTHORIZED, "log in first\n")
        view = parsed[0]
        connection.multical_viewer = Viewer(
            user_id, cookie, view.robot_id, view.session_id, view.embedded, view.program_id
        )
        return None

    # --- clients -----------------------------------------------------------------------

    def _connections(self) -> dict[int, Any]:
        """client id -> the live websockets connection (viser's own table)."""
        return dict(self.server._websock_server._live_connections)

    def _connect(self, client: Any) -> None:
        who = getattr(self._connections().get(client.client_id), "multical_viewer", None)
        if who is None:  # cannot happen through _admit; refuse rather than show a default
            self._close(client.client_id, WS_LOGIN_ENDED)
            return
        view = ClientView(client, self._database, who)  # seconds under load
        if not self._register(client.client_id, view):
            log.info("viewer client %s left while its view was built: not listed", client.client_id)

    def _register(self, client_id: int, view: ClientView) -> bool:
        """List ``view`` if its client is still connected (True); else drop it (False).

        viser runs sync connect and disconnect callbacks on its thread pool, each submitted on
        its own, so a socket that closes while ``_connect`` builds the view gets its
        ``_disconnect``, on another thread, before there is a view to remove. viser pops the
        client from its table (``get_clients``) BEFORE it submits the disconnect callbacks, and
        never lists a client id again; checked and inserted under ``_views_lock``, which
        ``_disconnect`` takes too: if the check sees the client, its pop, hence
        ``_disconnect``'s lock, come after the check, so ``_disconnect`` removes the view once
        it is in; if the check does not see it, nothing is listed."""
        with self._views_lock:
            if client_id not in self.server.get_clients():
                return False
            self._views[client_id] = view
            return True

    def _disconnect(self, client: Any) -> None:
        with self._views_lock:
            self._views.pop(client.client_id, None)

    def _close(self, client_id: int, code: int) -> None:
        connection = self._connections().get(client_id)
        loop = self.server._websock_server._background_event_loop
        if connection is not None and loop is not None:
            asyncio.run_coroutine_threadsafe(connection.close(code, "login ended"), loop)

    def sweep(self) -> None:
        """Close the connections whose login ended; drop the views of clients gone; redraw
        views whose data changed."""
        for client_id, connection in self._connections().items():
            who: Viewer | None = getattr(connection, "multical_viewer", None)
            with self._database.session(write=False) as db:
                user = cookie_user(db, who.cookie) if who is not None else None
                live = user is not None and who is not None and user.id == who.user_id
            if not live:
                log.info("closing viewer connection %s: its login ended", client_id)
                self._close(client_id, WS_LOGIN_ENDED)
        with self._views_lock:
            # a second guard: a view whose client viser no longer lists (its _disconnect is
            # only due, or it escaped _register) is not shown nor refreshed. The snapshot is
            # taken under the lock: every listed view's client was live when it was inserted.
            listed = self.server.get_clients()
            gone = [client_id for client_id in self._views if client_id not in listed]
            for client_id in gone:
                del self._views[client_id]
            views = list(self._views.values())
        for client_id in gone:
            log.info("dropped the view of client %s: viser no longer lists it", client_id)
        for view in views:
            try:
                view.refresh_if_changed()
            except Exception:  # one view's bad data must not stop the others' refresh
                log.exception("refreshing the view of client %s", view.client.client_id)

    def _watch(self) -> None:
        while not self._stop.wait(self._recheck_s):
            try:
                self.sweep()
            except Exception:  # a database hiccup: try again at the next tick
                log.exception("viewer sweep")

    def summaries(self, user_id: int | None = None) -> dict[str, Any]:
        with self._views_lock:
            views = list(self._views.values())
        clients = [v.summary() for v in views if user_id is None or v.who.user_id == user_id]
        return {"running": True, "clients": sorted(clients, key=lambda c: c["client_id"])}

    def stop(self) -> None:
        self._stop.set()
        self.server.stop()


def _watch_parent(parent_pid: int, stop: threading.Event) -> None:
    """End with the parent (``multical serve``), even when it was killed."""
    while not stop.wait(1.0):
        if os.getppid() != parent_pid:
            stop.set()


def run(settings: Settings, host: str, port: int, parent_pid: int | None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    engine = make_engine(
        settings.resolved_database_url, busy_timeout_s=settings.sqlite_busy_timeout_s, pool_size=2
    )
    viewer = ViewerProcess(settings, Database(engine), host=host, port=port)
    if port and viewer.port != port:  # viser moves on when the port is taken: refuse instead
        print(
            f"multical: error: viewer port {port} is taken (MULTICAL_VIEWER_PORT)", file=sys.stderr
        )
        viewer.stop()
        return 1
    print(f"multical: viewer on http://{host}:{viewer.port} (proxied at /viser/)", file=sys.stderr)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    if parent_pid is not None:
        threading.Thread(target=_watch_parent, args=(parent_pid, stop), daemon=True).start()
    while not stop.wait(1.0):
        pass
    viewer.stop()
    engine.dispose()
    return 0
