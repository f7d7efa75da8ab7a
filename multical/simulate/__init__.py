"""Simulated MultiCal sessions with known truth, for tests, demos and studies."""

from multical.simulate.session import (
    PAPER_FIXTURE_W_MM,
    SimulationNoise,
    Truth,
    default_T_base_W,
    random_errors,
    reach_datum,
    simulate_session,
    simulate_validation,
    solve_position_ik,
    workspace_configurations,
)

__all__ = [
    "PAPER_FIXTURE_W_MM",
    "SimulationNoise",
    "Truth",
    "default_T_base_W",
    "random_errors",
    "reach_datum",
    "simulate_session",
    "simulate_validation",
    "solve_position_ik",
    "workspace_configurations",
]
