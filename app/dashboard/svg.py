"""Inline SVG charts, rendered on the server: a sparkline, the accuracy trend with its warning
and alarm lines and forecast, and an error histogram. Numbers carry units in their labels."""

from __future__ import annotations

import datetime as dt
import html
import math
from collections.abc import Callable, Sequence

from markupsafe import Markup


def _scale(lo: float, hi: float, a: float, b: float) -> tuple[float, float]:
    """Affine map [lo, hi] -> [a, b] as (gain, offset)."""
    span = hi - lo if hi > lo else 1.0
    gain = (b - a) / span
    return gain, a - lo * gain


def sparkline(values: Sequence[float], *, limit_mm: float | None = None, width: int = 120,
              height: int = 28, label: str = "") -> Markup:  # fmt: skip
    """A small line of the last values (mm), with the alarm level as a dashed line."""
    if not values:
        return Markup('<span class="muted">no checks</span>')
    hi = max([*values, limit_mm or 0.0]) * 1.1 or 1.0
    gx, ox = _scale(0, max(len(values) - 1, 1), 2, width - 2)
    gy, oy = _scale(0.0, hi, height - 2, 2)
    pts = " ".join(f"{i * gx + ox:.1f},{v * gy + oy:.1f}" for i, v in enumerate(values))
    limit = ""
    if limit_mm is not None:
        y = limit_mm * gy + oy
        limit = f'<line x1="0" x2="{width}" y1="{y:.1f}" y2="{y:.1f}" class="lim-alarm"/>'
    title = html.escape(label or f"last {len(values)} checks, max {max(values):.3f} mm")
    return Markup(
        f'<svg class="spark" width="{width}" height="{height}" viewBox="0 0 {width} {height}" '
        f'role="img" aria-label="{title}"><title>{title}</title>{limit}'
        f'<polyline points="{pts}" class="line"/></svg>'
    )


def sig(x: float, digits: int = 3) -> str:
    """``x`` with ``digits`` significant digits, never in exponent form for plant numbers."""
    if x == 0 or not math.isfinite(x):
        return f"{x:g}"
    decimals = max(digits - 1 - math.floor(math.log10(abs(x))), 0)
    return f"{x:.{decimals}f}"


# time-axis steps (s) and how their ticks are labelled (strftime, on UTC; app.js rewrites them
# in the browser's zone from data-ts)
_TIME_STEPS = (
    (60, "%H:%M"), (300, "%H:%M"), (900, "%H:%M"), (1800, "%H:%M"), (3600, "%H:%M"),
    (7200, "%H:%M"), (3 * 3600, "%H:%M"), (6 * 3600, "%H:%M"), (12 * 3600, "%d %b %H:%M"),
    (86400, "%d %b"), (2 * 86400, "%d %b"), (7 * 86400, "%d %b"), (14 * 86400, "%d %b"),
    (30 * 86400, "%d %b"), (91 * 86400, "%b %Y"), (365 * 86400, "%Y"),
)  # fmt: skip


def time_ticks(t0: float, t1: float, max_ticks: int = 7) -> tuple[list[float], str]:
    """Tick times (Unix s, on whole steps) inside [t0, t1] and their strftime label format."""
    span = max(t1 - t0, 1.0)
    step, fmt = next(((s, f) for s, f in _TIME_STEPS if span / s <= max_ticks), (365 * 86400, "%Y"))
    if span > 86400 and "%d" not in fmt:
        fmt = "%d %b %H:%M"  # hours over more than a day: "18:00" would stand twice
    first = math.ceil(t0 / step) * step
    return [first + k * step for k in range(int((t1 - first) // step) + 1)], fmt


def value_ticks(hi: float, n: int = 5) -> list[float]:
    """0 and round steps (1, 2, 2.5, 5 x 10^k) up to at least hi."""
    raw = max(hi, 1e-9) / (n - 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    return [k * step for k in range(math.ceil(hi / step - 1e-9) + 1)]


def _utc(t: float) -> dt.datetime:
    return dt.datetime.fromtimestamp(t, dt.UTC)


def _stamp(t: float) -> str:
    return _utc(t).strftime("%Y-%m-%d %H:%M:%S UTC")


def _tip(t: float, before: str = "", after: str = "") -> str:
    """A tooltip with a time: UTC here, rewritten in the page's zone by static/times.js
    (``data-ts``, the text around it in ``data-pre`` / ``data-post``)."""
    iso = _utc(t).isoformat(timespec="seconds")
    return (f'<title data-ts="{iso}" data-pre="{before}" data-post="{after}">'
            f"{before}{_stamp(t)}{after}</title>")  # fmt: skip


def trend(times: Sequence[dt.datetime], drift_mm: Sequence[float | None], *, warning_mm: float,
          alarm_mm: float, now: dt.datetime, device_mm: Sequence[float | None] = (),
          forecast_slope_mm_per_day: float | None = None,
          width: int = 760, height: int = 260) -> Markup:  # fmt: skip
    """Robot drift and device offset (mm) on a real time axis, with the warning and alarm lines
    (they hold for both) and the drift forecast from ``now`` forward, never below 0 mm. Each
    check is a point whose tooltip gives its time and exact values."""
    left, right, top, bottom = 60, 14, 12, 34
    if not times:
        return Markup('<p class="muted">No checks yet: the trend starts with the first check.</p>')
    ts = [t.timestamp() for t in times]
    t0, t_last, t_now = ts[0], ts[-1], max(now.timestamp(), ts[-1])
    horizon = max((t_now - t0) * 0.25, 3600.0) if forecast_slope_mm_per_day is not None else 0.0
    t_end = max(t_now + horizon, t0 + 60.0)
    values = [v for v in [*drift_mm, *device_mm] if v is not None]
    yt = value_ticks(max([*values, alarm_mm]) * 1.1)
    hi = yt[-1]
    gx, ox = _scale(t0, t_end, left, width - right)
    gy, oy = _scale(0.0, hi, height - bottom, top)

    def x(t: float) -> float:
        return t * gx + ox

    def y(v: float) -> float:
        return v * gy + oy

    parts = [
        f'<svg class="trend" viewBox="0 0 {width} {height}" role="img" '
        f'aria-label="robot drift and device offset, mm, over time">'
        f"<title>robot drift and device offset, mm</title>"
    ]
    for v in yt:
        parts.append(
            f'<line x1="{left}" x2="{width - right}" y1="{y(v):.1f}" y2="{y(v):.1f}" class="grid"/>'
            f'<text x="{left - 6}" y="{y(v) + 4:.1f}" class="ax" text-anchor="end">'
            f"{round(v, 9):g} mm</text>"
        )
    ticks, fmt = time_ticks(t0, t_end)
    for t in ticks:
        parts.append(
            f'<line x1="{x(t):.1f}" x2="{x(t):.1f}" y1="{top}" y2="{height - bottom}" '
            'class="grid"/>'
            f'<text x="{x(t):.1f}" y="{height - bottom + 16}" class="ax tick" text-anchor="middle" '
            f'data-ts="{_utc(t).isoformat()}" data-fmt="{html.escape(fmt)}">'
            f"{_utc(t).strftime(fmt)}</text>"
        )
    for name, level in (("warning", warning_mm), ("alarm", alarm_mm)):
        parts.append(
            f'<line x1="{left}" x2="{width - right}" y1="{y(level):.1f}" y2="{y(level):.1f}" '
            f'class="lim-{name}"/><text x="{width - right - 4}" y="{y(level) - 4:.1f}" '
            f'class="ax lim-{name}-t" text-anchor="end">{name} {level:g} mm</text>'
        )
    if t_now > t0:
        parts.append(
            f'<line x1="{x(t_now):.1f}" x2="{x(t_now):.1f}" y1="{top}" y2="{height - bottom}" '
            f'class="now">{_tip(t_now, "now: ")}</line>'
        )
    for label, series, cls in (("robot drift", drift_mm, "line"),
                               ("device offset", device_mm, "line-device")):  # fmt: skip
        pts = [(t, v) for t, v in zip(ts, series, strict=False) if v is not None]
        if not pts:
            continue
        line = " ".join(f"{x(t):.1f},{y(v):.1f}" for t, v in pts)
        parts.append(f'<polyline points="{line}" class="{cls}"/>')
        parts.extend(
            f'<circle cx="{x(t):.1f}" cy="{y(v):.1f}" r="2.6" class="pt {cls}">'
            f"{_tip(t, after=f': {label} {v:.4f} mm')}</circle>"
            for t, v in pts
        )
    last = next((v for v in reversed(drift_mm) if v is not None), None)
    if forecast_slope_mm_per_day is not None and last is not None:
        parts.append(_forecast(t_last, last, t_now, t_end, forecast_slope_mm_per_day, x, y))
    parts.append("</svg>")
    return Markup("".join(parts))


def _forecast(t_last: float, v_last: float, t_now: float, t_end: float, slope_mm_per_day: float,
              x: Callable[[float], float], y: Callable[[float], float]) -> str:  # fmt: skip
    """The forecast line from now to t_end, stopped where it would reach 0 mm."""
    per_s = slope_mm_per_day / 86400.0
    v_now = max(v_last + per_s * (t_now - t_last), 0.0)
    if per_s < 0 and v_now > 0:
        t_end = min(t_end, t_now + v_now / -per_s)
    v_end = max(v_now + per_s * (t_end - t_now), 0.0) if v_now > 0 or per_s > 0 else 0.0
    return (
        f'<line x1="{x(t_now):.1f}" y1="{y(v_now):.1f}" x2="{x(t_end):.1f}" y2="{y(v_end):.1f}" '
        f'class="forecast"><title>forecast: {sig(slope_mm_per_day, 3)} mm/day</title></line>'
    )


HIST_MAX_BINS = 12
HIST_ROW_PX = 18


def histogram(errors_mm: Sequence[float], *, max_bins: int = HIST_MAX_BINS,
              width: int = 420) -> Markup:  # fmt: skip
    """Distribution of errors (mm) after calibration: one row per bin, as many bins as there
    are values up to ``max_bins``, so a few values make a small chart (its height is fixed
    by its rows, never by the page's width; app.css ``svg.hist``). Each row names its range
    in mm and its count."""
    if not errors_mm:
        return Markup('<p class="muted">No validation errors yet.</p>')
    bins = max(min(len(errors_mm), max_bins), 1)
    hi = max(errors_mm) or 1.0
    counts = [0] * bins
    for e in errors_mm:
        counts[min(int(e / hi * bins), bins - 1)] += 1
    top = max(counts)
    left, right, pad, axis = 128, 34, 6, 22
    height = pad + bins * HIST_ROW_PX + axis
    span = width - left - right
    parts = [
        f'<svg class="hist" width="{width}" height="{height}" viewBox="0 0 {width} {height}" '
        f'role="img" aria-label="errors after calibration: {len(errors_mm)} values, mm" '
        f'data-bins="{bins}"><title>errors after calibration, mm: {len(errors_mm)} targets'
        "</title>"
    ]
    for i, c in enumerate(counts):
        y = pad + i * HIST_ROW_PX
        lo_mm, hi_mm = i * hi / bins, (i + 1) * hi / bins
        w = span * c / top
        parts.append(
            f'<text x="{left - 6}" y="{y + 13}" class="ax" text-anchor="end">'
            f"{lo_mm:.3f}-{hi_mm:.3f} mm</text>"
            f'<rect x="{left}" y="{y + 2}" width="{w:.1f}" height="{HIST_ROW_PX - 4}" '
            f'class="bar"><title>{c} of {len(errors_mm)} in {lo_mm:.3f}-{hi_mm:.3f} mm'
            "</title></rect>"
            f'<text x="{left + w + 4:.1f}" y="{y + 13}" class="ax">{c}</text>'
        )
    base = pad + bins * HIST_ROW_PX
    parts.append(
        f'<line x1="{left}" x2="{left}" y1="{pad}" y2="{base}" class="grid"/>'
        f'<text x="{left}" y="{base + 15}" class="ax">number of targets (max {top})</text></svg>'
    )
    return Markup("".join(parts))
