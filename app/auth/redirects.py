"""Where to send a browser after it logs in: a path on this origin, or ``/``.

``next`` comes from the query string, so anyone can write a link that sets it. Before a browser
parses a URL it strips leading and trailing C0 controls and spaces, removes every tab and
newline, and treats ``\\`` as ``/`` (the WHATWG URL standard), so ``/\\evil.example`` and
``/\\t/evil.example`` both mean ``//evil.example``: another host. Rather than copy that
normalisation, accept only what no normalisation can turn into another origin: ``/`` then a
character that is neither ``/`` nor ``\\``, and no control character, space or backslash
anywhere (a real path has them percent-encoded). The page's script checks again with the
browser's own parser (``new URL``, app/dashboard/static/app.js).
"""

from __future__ import annotations

import re
from urllib.parse import urlsplit

_SAME_ORIGIN_PATH = re.compile(r"/(?![/\\])[^\x00-\x20\x7f\\]*")


def same_origin_path(target: str | None) -> str:
    """``target`` when it is a path on this origin (with its query and fragment), else ``/``."""
    if not target or not _SAME_ORIGIN_PATH.fullmatch(target):
        return "/"
    parts = urlsplit(target)
    if parts.scheme or parts.netloc:
        return "/"
    return target
