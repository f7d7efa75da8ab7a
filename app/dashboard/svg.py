"""Inline SVG charts, rendered on the server: a sparkline, the accuracy trend with its warning
and alarm lines and forecast, and an error histogram. Numbers carry units in their labels."""

from __future__ import annotations

import datetime as dt
import html
from collections.abc import Sequence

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


def trend(times: Sequence[dt.datetime], values_mm: Sequence[float], *, warning_mm: float,
          alarm_mm: float, forecast_slope_mm_per_day: float | None = None,
          width: int = 760, height: int = 240) -> Markup:  # fmt: skip
    """Robot drift (mm) over time with warning/alarm lines and the forecast line."""
    left, right, top, bottom = 56, 12, 12, 30
    if not values_mm:
        return Markup('<p class="muted">No checks yet: the trend starts with the first check.</p>')
    t0, t1 = times[0].timestamp(), times[-1].timestamp()
    t_end = t1 + max((t1 - t0) * 0.25, 86400.0) if forecast_slope_mm_per_day else t1
    hi = max([*values_mm, alarm_mm]) * 1.15
    gx, ox = _scale(t0, t_end if t_end > t0 else t0 + 1, left, width - right)
    gy, oy = _scale(0.0, hi, height - bottom, top)
    parts = [
        f'<svg class="trend" viewBox="0 0 {width} {height}" role="img" '
        f'aria-label="robot drift trend, mm"><title>robot drift, mm</title>'
    ]
    for k in range(5):  # y grid with mm labels
        v = hi * k / 4
        y = v * gy + oy
        parts.append(
            f'<line x1="{left}" x2="{width - right}" y1="{y:.1f}" y2="{y:.1f}" class="grid"/>'
            f'<text x="{left - 6}" y="{y + 4:.1f}" class="ax" text-anchor="end">{v:.2f} mm</text>'
        )
    for name, level in (("warning", warning_mm), ("alarm", alarm_mm)):
        y = level * gy + oy
        parts.append(
            f'<line x1="{left}" x2="{width - right}" y1="{y:.1f}" y2="{y:.1f}" class="lim-{name}"/>'
            f'<text x="{width - right - 4}" y="{y - 4:.1f}" class="ax lim-{name}-t" '
            f'text-anchor="end">{name} {level:.2f} mm</text>'
        )
    pts = " ".join(
        f"{t.timestamp() * gx + ox:.1f},{v * gy + oy:.1f}"
        for t, v in zip(times, values_mm, strict=True)
    )
    parts.append(f'<polyline points="{pts}" class="line"/>')
    if forecast_slope_mm_per_day is not None:
        v_end = values_mm[-1] + forecast_slope_mm_per_day * (t_end - t1) / 86400.0
        parts.append(
            f'<line x1="{t1 * gx + ox:.1f}" y1="{values_mm[-1] * gy + oy:.1f}" '
            f'x2="{t_end * gx + ox:.1f}" y2="{v_end * gy + oy:.1f}" class="forecast"/>'
        )
    for t in (t0, t1):
        label = dt.datetime.fromtimestamp(t, dt.UTC).strftime("%Y-%m-%d")
        parts.append(
            f'<text x="{t * gx + ox:.1f}" y="{height - 8}" class="ax" '
            f'text-anchor="middle">{label}</text>'
        )
    parts.append("</svg>")
    return Markup("".join(parts))


def histogram(errors_mm: Sequence[float], *, bins: int = 12, width: int = 360,
              height: int = 160) -> Markup:  # fmt: skip
    """Distribution of errors (mm) after calibration."""
    if not errors_mm:
        return Markup('<p class="muted">No validation errors yet.</p>')
    left, bottom = 30, 28
    hi = max(errors_mm) or 1.0
    counts = [0] * bins
    for e in errors_mm:
        counts[min(int(e / hi * bins), bins - 1)] += 1
    top = max(counts)
    bw = (width - left - 4) / bins
    parts = [
        f'<svg class="hist" viewBox="0 0 {width} {height}" role="img" '
        f'aria-label="error histogram, mm"><title>errors after calibration, mm</title>'
    ]
    for i, c in enumerate(counts):
        h = (height - bottom - 8) * c / top
        parts.append(
            f'<rect x="{left + i * bw:.1f}" y="{height - bottom - h:.1f}" width="{bw - 1:.1f}" '
            f'height="{h:.1f}" class="bar"><title>{c} in {i * hi / bins:.3f}-'
            f"{(i + 1) * hi / bins:.3f} mm</title></rect>"
        )
    parts.append(
        f'<text x="{left}" y="{height - 8}" class="ax">0 mm</text>'
        f'<text x="{width - 4}" y="{height - 8}" class="ax" text-anchor="end">{hi:.3f} mm</text>'
        f'<text x="{left - 4}" y="16" class="ax" text-anchor="end">{top}</text></svg>'
    )
    return Markup("".join(parts))
