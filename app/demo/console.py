"""What the demo says: progress lines on stderr, one-line errors, API answers checked."""

from __future__ import annotations

import sys
import time
from typing import Any

import httpx

_T0 = time.monotonic()


class DemoError(Exception):
    """Bad options or a plant that would not come up: one line for the user."""


def say(line: str) -> None:
    """Progress on stderr (stdout is the JSON summary)."""
    print(f"[{time.monotonic() - _T0:6.1f} s] {line}", file=sys.stderr, flush=True)


def ok(r: httpx.Response) -> Any:
    if not r.is_success:
        raise DemoError(f"{r.request.method} {r.request.url.path}: {r.status_code} {r.text[:300]}")
    return r.json()


def fetch_all(op: httpx.Client, path: str, **params: Any) -> list[dict[str, Any]]:
    """Every item of a paged list endpoint."""
    items: list[dict[str, Any]] = []
    while True:
        page = ok(op.get(path, params={**params, "limit": 500, "offset": len(items)}))
        items += page["items"]
        if not page["items"] or len(items) >= page["total"]:
            return items
