"""The robot page's trend chart (app.dashboard.svg.trend) and forecast text, as data: a real
time axis, both series with the thresholds, the forecast from now on and never below 0 mm,
rates in 2-3 significant digits, exact values on hover."""

from __future__ import annotations

import datetime as dt
import itertools
import xml.etree.ElementTree as ET
from types import SimpleNamespace
from typing import Any

from app.dashboard.outlook import outlook
from app.dashboard.svg import sig, time_ticks, trend, value_ticks

T0 = dt.datetime(2026, 12, 16, 6, 0, tzinfo=dt.UTC)
SVG = "{http://www.w3.org/2000/svg}"


def _svg(markup: str) -> ET.Element:
    return ET.fromstring(markup.replace("<svg ", '<svg xmlns="http://www.w3.org/2000/svg" ', 1))


def _chart(drift: list[float], device: list[float], slope: float | None, now: dt.datetime,
           hours: float = 2.0) -> tuple[ET.Element, list[dt.datetime]]:  # fmt: skip
    times = [T0 + dt.timedelta(hours=hours * i) for i in range(len(drift))]
    svg = trend(times, drift, device_mm=device, warning_mm=0.3, alarm_mm=0.5, now=now,
                forecast_slope_mm_per_day=slope)  # fmt: skip
    return _svg(str(svg)), times


def test_two_days_of_checks_get_day_ticks_not_one_overprinted_label() -> None:
    drift = [0.01 * i for i in range(25)]  # every 2 h for 2 days
    root, times = _chart(drift, [0.02] * 25, None, times_end := T0 + dt.timedelta(hours=48))
    ticks = [t for t in root.iter(f"{SVG}text") if "tick" in t.get("class", "")]
    labels = [t.text for t in ticks]
    assert 3 <= len(labels) <= 8 and len(set(labels)) == len(labels), labels
    xs = [float(t.get("x", "0")) for t in ticks]
    assert xs == sorted(xs) and min(b - a for a, b in itertools.pairwise(xs)) > 40
    assert all(t.get("data-ts") for t in ticks)  # app.js relabels them in the browser's zone
    assert times[-1] == times_end


def test_a_day_and_a_bit_of_checks_gets_hour_ticks_that_name_their_day() -> None:
    """Between one and two days the ticks are 6 h apart: as hours alone "18:00" stood twice
    (seen on the demo's robot page after 30 simulated hours)."""
    for span_h in (25, 30, 41):
        ticks, fmt = time_ticks(T0.timestamp(), (T0 + dt.timedelta(hours=span_h)).timestamp())
        labels = [dt.datetime.fromtimestamp(t, dt.UTC).strftime(fmt) for t in ticks]
        assert len(ticks) >= 4 and len(set(labels)) == len(labels), (span_h, labels)
        assert "%d" in fmt and "%H" in fmt, fmt
    ticks, fmt = time_ticks(T0.timestamp(), (T0 + dt.timedelta(hours=12)).timestamp())
    assert fmt == "%H:%M"  # within a day the hours alone are unambiguous


def test_both_series_and_the_thresholds_are_drawn_with_exact_values_on_hover() -> None:
    root, _ = _chart([0.05, 0.1, 0.12], [0.0, 0.4, 0.41], None, T0 + dt.timedelta(hours=4))
    classes = [e.get("class") for e in root.iter(f"{SVG}polyline")]
    assert classes == ["line", "line-device"]
    texts = " ".join(t.text or "" for t in root.iter(f"{SVG}text"))
    assert "warning 0.3 mm" in texts and "alarm 0.5 mm" in texts and "0.2 mm" in texts
    hover = [t.text for t in root.iter(f"{SVG}title")]
    assert "2026-12-16 08:00:00 UTC: device offset 0.4000 mm" in hover
    assert "2026-12-16 10:00:00 UTC: robot drift 0.1200 mm" in hover


def _forecast_line(root: ET.Element) -> ET.Element:
    (line,) = [e for e in root.iter(f"{SVG}line") if e.get("class") == "forecast"]
    return line


def test_the_forecast_starts_now_and_never_goes_below_zero() -> None:
    drift = [0.3, 0.2, 0.1]  # improving: the fitted line would cross 0 mm
    now = T0 + dt.timedelta(hours=10)  # later than the last check (T0 + 4 h)
    root, _ = _chart(drift, [0.0] * 3, slope=-1.2, now=now)
    line = _forecast_line(root)
    (now_line,) = [e for e in root.iter(f"{SVG}line") if e.get("class") == "now"]
    assert float(line.get("x1", "0")) == float(now_line.get("x1", "1"))  # only the future
    baseline_y = max(float(e.get("y1", "0")) for e in root.iter(f"{SVG}line")
                     if e.get("class") == "grid" and e.get("x1") != e.get("x2"))  # fmt: skip
    assert float(line.get("y1", "0")) <= baseline_y and float(line.get("y2", "0")) <= baseline_y


def test_rates_have_two_or_three_significant_digits() -> None:
    assert sig(-118.3943) == "-118" and sig(283.7682, 2) == "284"
    assert sig(0.0123456) == "0.0123" and sig(0.00456, 2) == "0.0046" and sig(0.0) == "0"
    assert value_ticks(0.55)[-1] >= 0.55 and len(value_ticks(0.55)) <= 6
    ticks, fmt = time_ticks(0, 3600 * 5)
    assert fmt == "%H:%M" and len(ticks) <= 7


def _robot() -> Any:
    return SimpleNamespace(warning_level_mm=0.3, alarm_level_mm=0.5)


def test_the_outlook_speaks_of_the_future_only() -> None:
    now = T0 + dt.timedelta(days=3)
    fc = {"slope_mm_per_day": 0.0123456, "slope_sd_mm_per_day": 0.00456, "n": 21,
          "warning_at": T0 + dt.timedelta(days=1),  # already past: not a forecast
          "alarm_at": T0 + dt.timedelta(days=9)}  # fmt: skip
    o = outlook(fc, [0.1, 0.2], _robot(), now)
    assert o is not None
    assert o.rate == "+0.0123 mm/day (± 0.0046 mm/day, 21 checks)"
    warn, alarm = o.crossings
    assert warn.at is None and warn.text == "warning level (0.3 mm) not forecast"
    assert alarm.at == fc["alarm_at"] and alarm.text == "alarm level (0.5 mm) forecast at"
    above = outlook(fc, [0.1, 0.35], _robot(), now)
    assert above is not None and above.crossings[0].text == "above the warning level (0.3 mm) now"
