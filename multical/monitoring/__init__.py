"""Online accuracy monitoring, the pure maths (docs/monitoring.md): check evaluation against a
baseline with the device-versus-robot discrimination, check-target selection, alarm levels
with hysteresis and a trend forecast. No I/O, no service imports."""

from multical.monitoring.alarm import AlarmState, TrendForecast, trend_forecast, update_alarm
from multical.monitoring.check import (
    DEFAULT_DRIFT_PARAMETERS,
    CheckEvaluation,
    CheckModel,
    CheckReadings,
    evaluate_check,
    noise_floors,
)
from multical.monitoring.targets import CheckTargets, check_o3_mm, select_check_targets

__all__ = [
    "DEFAULT_DRIFT_PARAMETERS",
    "AlarmState",
    "CheckEvaluation",
    "CheckModel",
    "CheckReadings",
    "CheckTargets",
    "TrendForecast",
    "check_o3_mm",
    "evaluate_check",
    "noise_floors",
    "select_check_targets",
    "trend_forecast",
    "update_alarm",
]
