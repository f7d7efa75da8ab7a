"""Simulated MultiCal sessions with known truth, for tests, demos and studies."""

from multical.simulate.alignment import Alignment, AlignmentResult, align_to_datum
from multical.simulate.robot import JointCompliance, LumpedMass, RodSag, VirtualRobot
from multical.simulate.session import (
    PAPER_ENCODER_SD_DEG,
    PAPER_FIXTURE_W_MM,
    PAPER_MOUNTING_MEAN_MM,
    PAPER_TABLE_RMS_MM,
    SimulationNoise,
    Truth,
    default_T_base_W,
    paper_virtual_robot,
    per_axis_sd_from_mean_3d,
    random_errors,
    reach_datum,
    simulate_session,
    simulate_validation,
    solve_position_ik,
    workspace_configurations,
)

__all__ = [
    "PAPER_ENCODER_SD_DEG",
    "PAPER_FIXTURE_W_MM",
    "PAPER_MOUNTING_MEAN_MM",
    "PAPER_TABLE_RMS_MM",
    "Alignment",
    "AlignmentResult",
    "JointCompliance",
    "LumpedMass",
    "RodSag",
    "SimulationNoise",
    "Truth",
    "VirtualRobot",
    "align_to_datum",
    "default_T_base_W",
    "paper_virtual_robot",
    "per_axis_sd_from_mean_3d",
    "random_errors",
    "reach_datum",
    "simulate_session",
    "simulate_validation",
    "solve_position_ik",
    "workspace_configurations",
]
