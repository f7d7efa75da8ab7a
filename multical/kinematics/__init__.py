"""Kinematics: Hayati MDH forward kinematics, analytic parameter Jacobians, rigid transforms."""

from multical.kinematics.mdh import (
    COLUMNS,
    Chain,
    chain,
    fk_frames,
    fk_pose,
    fk_tcp,
    jacobian_from_chain,
    mdh_from_rows,
    mdh_to_rows,
    parameter_names,
    tcp_jacobian,
)

__all__ = [
    "COLUMNS",
    "Chain",
    "chain",
    "fk_frames",
    "fk_pose",
    "fk_tcp",
    "jacobian_from_chain",
    "mdh_from_rows",
    "mdh_to_rows",
    "parameter_names",
    "tcp_jacobian",
]
