"""The recalibration domain: the five-position workflow from proposal to active parameters."""
