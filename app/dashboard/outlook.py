"""What the robot page says about the drift forecast: a rate in 2-3 significant digits and each
level's crossing phrased against now (ahead, or already passed), never in the past tense of a
forecast."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Any

from app.dashboard.svg import sig
from app.models import Robot


@dataclass(frozen=True)
class Crossing:
    level: str  # warning | alarm
    level_mm: float
    at: dt.datetime | None  # the forecast time, when ahead of now
    text: str


@dataclass(frozen=True)
class Outlook:
    rate: str  # "+0.0123 mm/day (± 0.00456 mm/day, 21 checks)"
    crossings: list[Crossing]


def _crossing(
    level: str, level_mm: float, at: dt.datetime | None, last_mm: float | None, now: dt.datetime
) -> Crossing:
    if last_mm is not None and last_mm >= level_mm:
        return Crossing(level, level_mm, None, f"above the {level} level ({level_mm:g} mm) now")
    if at is None or at <= now:
        return Crossing(level, level_mm, None, f"{level} level ({level_mm:g} mm) not forecast")
    return Crossing(level, level_mm, at, f"{level} level ({level_mm:g} mm) forecast at")


def outlook(
    forecast: dict[str, Any] | None,
    drift_mm: list[float | None],
    robot: Robot,
    now: dt.datetime,
) -> Outlook | None:
    if not forecast:
        return None
    slope, sd = forecast["slope_mm_per_day"], forecast.get("slope_sd_mm_per_day") or 0.0
    last = next((v for v in reversed(drift_mm) if v is not None), None)
    sign = "+" if slope > 0 else ""
    rate = f"{sign}{sig(slope)} mm/day (± {sig(sd, 2)} mm/day, {forecast['n']} checks)"
    return Outlook(
        rate,
        [
            _crossing("warning", robot.warning_level_mm, forecast.get("warning_at"), last, now),
            _crossing("alarm", robot.alarm_level_mm, forecast.get("alarm_at"), last, now),
        ],
    )
