"""What the API's proxy and the viewer process agree on: the key, the view path, the cookie.

The viewer process serves nothing (page, scene, WebSocket) to a request without the key in
``KEY_HEADER``; only the API's proxy has it, and the proxy adds it only after its own login
check. The WebSocket needs a live login session besides (the proxy forwards the browser's
cookie), and the viewer closes it when that session ends.

A page asks for its view in the query (``/viser/?robot_id=3&session_id=7``, the embedding
contract of the dashboard pages); the viser client drops the query when it derives its
WebSocket URL from the page's, so the proxy redirects to a path that carries the view
(``/viser/view/3/7/embed/``): the WebSocket then opens ``/viser/view/3/7/embed``. A
compensated program to show is one more part, ``/viser/?robot_id=3&program_id=9`` ->
``/viser/view/3/latest/embed/program/9/`` (WebSocket ``/viser/view/3/latest/embed/program/9``).
"""

from __future__ import annotations

import hashlib
import hmac
import re
from collections.abc import Mapping
from dataclasses import dataclass
from http.cookies import CookieError, SimpleCookie

from app.settings import DEVELOPMENT_SECRET, Settings

KEY_HEADER = "X-Multical-Viewer-Key"
VIEW_RE = re.compile(r"^/?view/(\d+|any)/(\d+|latest)/(embed|full)(?:/program/(\d+))?/?")


def viewer_key(settings: Settings) -> str:
    """MULTICAL_VIEWER_SECRET, else one derived from the secret key (the API replicas and the
    viewer process of a plant share MULTICAL_SECRET_KEY already)."""
    if settings.viewer_secret:
        return settings.viewer_secret
    return hmac.new(settings.secret_key.encode(), b"multical-viewer/1", hashlib.sha256).hexdigest()


def development_key_refusal(settings: Settings, environ: Mapping[str, str]) -> str | None:
    """Why a standalone viewer must not start (None: it may): with no MULTICAL_VIEWER_SECRET
    and the development MULTICAL_SECRET_KEY its key is one anyone can compute from the
    published source. Allowed only where the environment says development in so many words
    (MULTICAL_ENVIRONMENT=development set, not merely the default)."""
    if settings.viewer_secret or settings.secret_key != DEVELOPMENT_SECRET:
        return None
    if environ.get("MULTICAL_ENVIRONMENT", "").strip().lower() == "development":
        return None
    return (
        "the viewer's key would be derived from the development MULTICAL_SECRET_KEY, which "
        "anyone can compute: set MULTICAL_SECRET_KEY (the API's) or MULTICAL_VIEWER_SECRET "
        "to a secret of your own, or set MULTICAL_ENVIRONMENT=development to run it on a "
        "development machine"
    )


def key_ok(given: str | None, key: str) -> bool:
    return bool(given) and hmac.compare_digest(str(given).encode(), key.encode())


@dataclass(frozen=True)
class ViewPath:
    robot_id: int | None
    session_id: int | None
    embedded: bool
    program_id: int | None = None

    def path(self) -> str:
        robot = "any" if self.robot_id is None else str(self.robot_id)
        session = "latest" if self.session_id is None else str(self.session_id)
        program = "" if self.program_id is None else f"/program/{self.program_id}"
        return f"view/{robot}/{session}/{'embed' if self.embedded else 'full'}{program}"


def parse_view(path: str) -> tuple[ViewPath, str] | None:
    """(the view, the rest of the path) of ``view/R/S/MODE/rest``; None if not a view path."""
    m = VIEW_RE.match(path)
    if m is None:
        return None
    robot, session, mode, program = m.groups()
    view = ViewPath(
        None if robot == "any" else int(robot),
        None if session == "latest" else int(session),
        mode == "embed",
        None if program is None else int(program),
    )
    return view, path[m.end() :]


def cookie_value(header: str | None, name: str) -> str | None:
    if not header:
        return None
    jar: SimpleCookie = SimpleCookie()
    try:
        jar.load(header)
    except CookieError:
        return None
    morsel = jar.get(name)
    return morsel.value if morsel is not None else None
