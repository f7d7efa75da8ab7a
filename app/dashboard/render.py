"""The page templates and their filters: lengths in mm with the unit, times to the second."""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from urllib.parse import quote, urlencode

from fastapi.templating import Jinja2Templates
from markupsafe import Markup

from app.dashboard import svg

DASH = "\u2013"  # shown for a missing value
templates = Jinja2Templates(directory=str(Path(__file__).parent / "templates"))


def mm(v: float | None, digits: int = 3) -> str:
    return DASH if v is None else f"{v:.{digits}f} mm"


def ts(t: dt.datetime | None) -> Markup | str:
    """A time to the second: UTC in the page, rewritten in the browser's (or the user's pinned)
    zone by static/times.js from ``datetime``; the ISO form with its zone on hover."""
    if t is None:
        return DASH
    iso = t.astimezone(dt.UTC).isoformat(timespec="seconds")
    return Markup(f'<time datetime="{iso}" title="{iso}">{t:%Y-%m-%d %H:%M:%S} UTC</time>')


def age(seconds: float | None) -> str:
    """A duration for people: 45 s, 25 min, 3.2 h, 2.1 d."""
    if seconds is None:
        return DASH
    s = max(seconds, 0.0)
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    if s < 172800:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.1f} d"


def with_query(params: dict[str, object], **changes: object) -> str:
    """``?a=1&b=2`` from params with changes applied (None drops a key): paging, filter links."""
    merged = {**params, **changes}
    return "?" + urlencode({k: v for k, v in merged.items() if v not in (None, "")})


templates.env.globals.update(sparkline=svg.sparkline, quote=quote, with_query=with_query)
templates.env.filters["mm"] = mm
templates.env.filters["ts"] = ts
templates.env.filters["age"] = age
