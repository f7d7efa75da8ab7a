"""Alarm levels with hysteresis, and a robust trend with a forecast of the crossing time.

Pure functions over small frozen values: the service stores an :class:`AlarmState` per robot
(and one per device) and feeds each check's value through :func:`update_alarm`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from multical.measurement.errors import InputError

Level = Literal["ok", "warning", "alarm"]
_RANK: dict[Level, int] = {"ok": 0, "warning": 1, "alarm": 2}


@dataclass(frozen=True)
class AlarmState:
    """level : current level; changed : whether the last update changed it;
    value_mm : the last value fed in (None before the first); checks_at_level : updates since
    the level was entered (1 on entry)."""

    level: Level = "ok"
    changed: bool = False
    value_mm: float | None = None
    checks_at_level: int = 0


def update_alarm(
    state: AlarmState, value_mm: float, warning_mm: float, alarm_mm: float, hysteresis_mm: float
) -> AlarmState:
    """The next state after one value (mm).

    A level is entered as soon as ``value_mm >= its level``; it is left downwards only when
    the value falls below ``level - hysteresis_mm`` (so a value hovering at a level does not
    chatter). Rising to alarm is immediate from any level; leaving alarm can land on warning.
    """
    if not (np.isfinite(warning_mm) and np.isfinite(alarm_mm) and 0 <= warning_mm <= alarm_mm):
        raise InputError(
            "warning_mm", f"is {warning_mm} with alarm_mm {alarm_mm}; need 0 <= warning <= alarm"
        )
    if not (np.isfinite(hysteresis_mm) and 0 <= hysteresis_mm <= warning_mm):
        raise InputError(
            "hysteresis_mm",
            f"is {hysteresis_mm}; give 0 <= hysteresis <= warning_mm ({warning_mm})",
        )
    if not np.isfinite(value_mm):
        raise InputError("value_mm", f"is {value_mm}; skip a check that produced no value")
    v = float(value_mm)
    up: Level = "alarm" if v >= alarm_mm else "warning" if v >= warning_mm else "ok"
    # Level kept when falling: the highest level whose lower edge (minus hysteresis) is below v.
    hold: Level = (
        "alarm"
        if v >= alarm_mm - hysteresis_mm
        else "warning"
        if v >= warning_mm - hysteresis_mm
        else "ok"
    )
    current = state.level
    if _RANK[up] > _RANK[current]:
        new = up
    elif _RANK[hold] < _RANK[current]:
        new = hold
    else:
        new = current
    changed = new != current
    count = 1 if changed else state.checks_at_level + 1
    return AlarmState(new, changed, v, count)


@dataclass(frozen=True)
class TrendForecast:
    """A robust straight line ``value = intercept_mm + slope_mm_per_s * t`` and its forecast.

    slope_mm_per_s, slope_sd_mm_per_s : slope and its standard error;
    intercept_mm : value at t = 0; sigma_mm : robust scale of the residuals (MAD);
    n : points used; crossing_s : time at which the line reaches the level (None if the slope
    is not positive and significant); crossing_sd_s : its standard error (delta method);
    already_above : the fitted value at the last time is at or above the level.
    """

    slope_mm_per_s: float
    slope_sd_mm_per_s: float
    intercept_mm: float
    sigma_mm: float
    n: int
    crossing_s: float | None
    crossing_sd_s: float | None
    already_above: bool


def trend_forecast(
    times_s: ArrayLike,
    values_mm: ArrayLike,
    level_mm: float,
    *,
    significance: float = 3.0,
    huber_c: float = 1.345,
    iterations: int = 50,
) -> TrendForecast:
    """Robust linear trend of values_mm (n,) over times_s (n,) and when it reaches level_mm.

    Huber M-estimate by iteratively reweighted least squares (scale: MAD of the residuals,
    tuning ``huber_c``), started from ordinary least squares; the covariance is the weighted
    least-squares one with the robust scale. The crossing is forecast only when the slope is
    positive by ``significance`` standard errors; otherwise ``crossing_s`` is None.
    """
    t = np.asarray(times_s, dtype=float).ravel()
    y = np.asarray(values_mm, dtype=float).ravel()
    if t.shape != y.shape:
        raise InputError("values_mm", f"has {y.size} values for {t.size} times_s; give one each")
    if t.size < 3:
        raise InputError("times_s", f"has {t.size} points; a trend with uncertainty needs >= 3")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise InputError("values_mm", "contains non-finite values; drop those checks")
    if np.ptp(t) <= 0:
        raise InputError("times_s", "are all equal; a trend needs checks at different times")
    t0 = float(t.mean())
    A = np.column_stack([np.ones_like(t), t - t0])  # centred: intercept and slope decouple
    w = np.ones_like(y)
    beta = np.linalg.lstsq(A, y, rcond=None)[0]
    scale = 0.0
    for _ in range(iterations):
        r = y - A @ beta
        scale = float(1.4826 * np.median(np.abs(r - np.median(r))))
        if scale <= 1e-15:
            scale = float(np.sqrt(np.mean(r**2))) or 1e-15
        u = np.abs(r) / (huber_c * scale)
        w = np.where(u <= 1.0, 1.0, 1.0 / np.maximum(u, 1e-300))
        sw = np.sqrt(w)
        new = np.linalg.lstsq(A * sw[:, None], y * sw, rcond=None)[0]
        if np.allclose(new, beta, rtol=0, atol=1e-12 * (1.0 + np.abs(beta).max())):
            beta = new
            break
        beta = new
    r = y - A @ beta
    dof = max(t.size - 2, 1)
    s2 = float(np.sum(w * r**2) / dof)
    cov = s2 * np.linalg.inv((A * w[:, None]).T @ A)
    a, b = float(beta[0]), float(beta[1])
    slope_sd = float(np.sqrt(cov[1, 1]))
    intercept = a - b * t0
    already = a + b * (float(t.max()) - t0) >= level_mm
    crossing: float | None = None
    crossing_sd: float | None = None
    if b > 0 and b > significance * slope_sd:
        dt = (level_mm - a) / b  # from t0
        crossing = t0 + dt
        # d(dt)/da = -1/b, d(dt)/db = -dt/b
        g = np.array([-1.0 / b, -dt / b])
        crossing_sd = float(np.sqrt(g @ cov @ g))
    return TrendForecast(b, slope_sd, intercept, scale, int(t.size), crossing, crossing_sd, already)
