"""Identification of MDH errors and the device pose from MultiCal sessions."""

from multical.identify.calibrate import calibrate
from multical.identify.noise import NoiseModel
from multical.identify.result import RESULT_FORMAT, CalibrationResult, load_result

__all__ = ["RESULT_FORMAT", "CalibrationResult", "NoiseModel", "calibrate", "load_result"]
