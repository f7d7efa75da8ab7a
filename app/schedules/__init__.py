"""Schedules: when a robot's checks fall due (the scheduler task lands with monitoring)."""
