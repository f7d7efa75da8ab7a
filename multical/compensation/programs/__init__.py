"""Controller programs compensated in place: ABB RAPID, KUKA KRL, Universal Robots script."""

from multical.compensation.programs.core import (
    EXTENSIONS,
    JOINT_MODES,
    MAX_JOINT_CHANGE_DEG,
    JointMode,
    ProgramCompensation,
    TargetRecord,
    compensate_program,
    parse_joint_targets,
    parse_program,
)
from multical.compensation.programs.text import ProgramError

__all__ = [
    "EXTENSIONS",
    "JOINT_MODES",
    "MAX_JOINT_CHANGE_DEG",
    "JointMode",
    "ProgramCompensation",
    "ProgramError",
    "TargetRecord",
    "compensate_program",
    "parse_joint_targets",
    "parse_program",
]
