"""Checks: targets, baselines, due checks, evaluation and the accuracy trend."""
