"""Alarms: hysteresis conditions, lifecycle, stop flag, webhook notifications."""
