"""Jobs for a cell gateway: checks and calibration measurements with their targets."""
