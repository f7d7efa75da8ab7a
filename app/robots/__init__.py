"""Cells, robots, rods, fixtures and parameter versions."""
