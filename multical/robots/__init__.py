"""Robots: the MDH model with joint limits, presets, and the MultiCal rod."""

from multical.robots.model import Robot
from multical.robots.presets import PRESETS, preset, staubli_tx90
from multical.robots.rod import Rod

__all__ = ["PRESETS", "Robot", "Rod", "preset", "staubli_tx90"]
