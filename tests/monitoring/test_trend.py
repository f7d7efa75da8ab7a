"""The robust trend fit and its forecast of the crossing time."""

from __future__ import annotations

import numpy as np
import pytest

from multical.measurement.errors import InputError
from multical.monitoring import trend_forecast

DAY_S = 86400.0


def test_recovers_a_known_slope_and_crossing_time_despite_noise_and_outliers():
    rng = np.random.default_rng(1)
    t = np.arange(40) * 0.5 * DAY_S  # two checks a day for 20 days
    slope = 0.004 / DAY_S  # 4 um a day
    y = 0.030 + slope * t + rng.normal(0, 0.003, t.size)
    y[[31, 35, 38]] += 0.1  # three bad checks late in the series (they bias a plain fit)
    f = trend_forecast(t, y, level_mm=0.20)
    assert f.slope_mm_per_s == pytest.approx(slope, rel=0.1)
    assert abs(f.slope_mm_per_s - slope) < 3 * f.slope_sd_mm_per_s
    true_cross = (0.20 - 0.030) / slope  # 42.5 days
    assert f.crossing_s is not None and f.crossing_sd_s is not None
    assert f.crossing_s == pytest.approx(true_cross, rel=0.1)
    assert abs(f.crossing_s - true_cross) < 3 * f.crossing_sd_s
    assert not f.already_above
    # ordinary least squares is pulled off by the outliers more than the robust fit
    ols = np.polyfit(t, y, 1)[0]
    assert abs(f.slope_mm_per_s - slope) < abs(ols - slope)


def test_the_slope_uncertainty_is_calibrated():
    rng = np.random.default_rng(2)
    t = np.linspace(0, 10 * DAY_S, 30)
    z = []
    for _ in range(200):
        y = 0.05 + 1e-8 * t + rng.normal(0, 0.002, t.size)
        f = trend_forecast(t, y, 1.0)
        z.append((f.slope_mm_per_s - 1e-8) / f.slope_sd_mm_per_s)
    assert 0.8 < np.std(z) < 1.25


def test_flat_and_falling_series_forecast_nothing():
    rng = np.random.default_rng(3)
    t = np.arange(30) * DAY_S
    flat = trend_forecast(t, 0.05 + rng.normal(0, 0.003, t.size), 0.2)
    assert flat.crossing_s is None
    falling = trend_forecast(t, 0.15 - 0.002 * np.arange(30) + rng.normal(0, 0.003, 30), 0.2)
    assert falling.crossing_s is None and falling.slope_mm_per_s < 0


def test_a_series_already_above_the_level_says_so():
    t = np.arange(10.0)
    f = trend_forecast(t, 0.1 + 0.01 * t, 0.15)
    assert f.already_above
    assert f.crossing_s == pytest.approx(5.0)


def test_bad_inputs_name_the_argument():
    with pytest.raises(InputError, match="values_mm"):
        trend_forecast([0, 1, 2], [0.1, 0.2], 0.3)
    with pytest.raises(InputError, match="times_s"):
        trend_forecast([1, 1, 1], [0.1, 0.2, 0.3], 0.3)
