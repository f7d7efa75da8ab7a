"""The alarm state machine: levels, hysteresis, no chattering."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from multical.measurement.errors import InputError
from multical.monitoring import AlarmState, update_alarm

LEVELS = {"warning_mm": 0.10, "alarm_mm": 0.20, "hysteresis_mm": 0.02}


def run(values):
    state, levels = AlarmState(), []
    for v in values:
        state = update_alarm(state, v, **LEVELS)
        levels.append(state.level)
    return state, levels


def test_a_value_hovering_at_the_warning_level_does_not_chatter():
    rng = np.random.default_rng(0)
    values = 0.10 + rng.uniform(-0.009, 0.009, 500)  # within half the hysteresis of the level
    values[0] = 0.101  # starts above: enters warning once
    _, levels = run(values)
    changes = sum(a != b for a, b in itertools.pairwise(levels))
    assert levels[0] == "warning"
    assert changes == 0
    # the same series without hysteresis flips level about every other check
    state, flips = AlarmState(), 0
    for v in values:
        new = update_alarm(state, v, 0.10, 0.20, 0.0)
        flips += new.changed
        state = new
    assert flips > 100


def test_levels_rise_at_the_level_and_clear_only_below_level_minus_hysteresis():
    values = [0.05, 0.10, 0.15, 0.20, 0.19, 0.181, 0.179, 0.09, 0.081, 0.079, 0.25, 0.0]
    _, levels = run(values)
    assert levels == [
        "ok",
        "warning",
        "warning",
        "alarm",
        "alarm",
        "alarm",  # 0.181 >= 0.20 - 0.02
        "warning",  # 0.179 < 0.18
        "warning",  # 0.09 >= 0.10 - 0.02
        "warning",
        "ok",  # 0.079 < 0.08
        "alarm",  # straight from ok
        "ok",  # straight down to ok
    ]


def test_state_reports_changes_and_time_at_level():
    state = update_alarm(AlarmState(), 0.15, **LEVELS)
    assert state.changed and state.level == "warning" and state.checks_at_level == 1
    state = update_alarm(state, 0.12, **LEVELS)
    assert not state.changed and state.checks_at_level == 2 and state.value_mm == 0.12


def test_bad_levels_name_the_argument():
    with pytest.raises(InputError, match="warning_mm"):
        update_alarm(AlarmState(), 0.1, 0.3, 0.2, 0.01)
    with pytest.raises(InputError, match="hysteresis_mm"):
        update_alarm(AlarmState(), 0.1, 0.1, 0.2, 0.5)
    with pytest.raises(InputError, match="value_mm"):
        update_alarm(AlarmState(), float("nan"), 0.1, 0.2, 0.01)
