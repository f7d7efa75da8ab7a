"""Measurement sessions (check | calibration | validation) and their readings."""
