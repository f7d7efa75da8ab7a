"""The viewer container's healthcheck: ``python -m app.viewer.healthcheck``: the viewer process
on MULTICAL_VIEWER_PORT answers ``/_multical/healthz`` (which needs no key and shows no data).
Exit 0 healthy, 1 unhealthy with the reason on stderr."""

from __future__ import annotations

import sys
import urllib.request

from app.settings import Settings


def check(port: int, timeout_s: float = 3.0) -> str | None:
    url = f"http://127.0.0.1:{port}/_multical/healthz"
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as r:
            return None if r.status == 200 else f"{url}: HTTP {r.status}"
    except OSError as exc:  # refused, timed out, or an HTTP error status
        return f"{url}: {exc}"


def main() -> int:
    problem = check(Settings().viewer_port)
    if problem is not None:
        print(f"unhealthy: {problem}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
