"""The joint path between measuring targets, shared by plans, check sets and the cells.

A target is measured in four moves (docs/gateway.md, "Moving to a target"): from where the
robot is (the previous target's approach point, or home at the start of a job) a
joint-interpolated move through ``via_joints_deg`` to the target's ``approach_joints_deg``
(the retreat point on the rod's end axis), a linear approach along that axis to
``joints_deg``, the reading, and the linear retreat back to the approach point.

Every configuration of a pool reaches home collision-free from its approach point
(:mod:`multical.planning.pool`, rejection 6), so a joint move that collides is routed via
home: :func:`via_home` says which. :func:`first_blocked_move` is what a cell checks before it
moves (the virtual cell refuses a path that would collide, as a controller's collision
monitor would stop it).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from multical.planning.collision import Cell, joint_move_free
from multical.robots.rod import Rod

Array = NDArray[np.float64]


def via_home(
    tcp_mdh: Array, rod: Rod, cell: Cell, q_approach_rad: ArrayLike, position_index: ArrayLike
) -> NDArray[np.bool_]:
    """(n,) True where the joint move into the k-th target's approach point (from the
    previous one's; the first target's from home, always free) collides, so the path goes
    via home. position_index : (n,) 0-based mounting positions; a move between two positions
    is checked with the device at the later one's (it is mounted there before the move)."""
    qa = np.atleast_2d(np.asarray(q_approach_rad, dtype=float))
    pos = np.asarray(position_index, dtype=np.int64).reshape(-1)
    out = np.zeros(len(qa), dtype=bool)
    if len(qa) > 1:
        ok = joint_move_free(tcp_mdh, rod, qa[:-1], qa[1:], np.maximum(pos[:-1], pos[1:]), cell)
        out[1:] = ~ok
    return out


def via_lists_deg(mask: NDArray[np.bool_], home_rad: ArrayLike) -> list[list[list[float]]]:
    """The ``via_joints_deg`` of each target from :func:`via_home`'s mask: ``[home]`` where
    the direct move collides, else ``[]`` (deg, 9 decimals like the plan's joints)."""
    home_deg = np.rad2deg(np.asarray(home_rad, dtype=float)).round(9).tolist()
    return [[list(home_deg)] if v else [] for v in np.asarray(mask, dtype=bool)]


def first_blocked_move(
    tcp_mdh: Array,
    rod: Rod,
    cell: Cell,
    waypoints_rad: Sequence[ArrayLike],
    position_index: int,
) -> int | None:
    """Index k of the first joint-interpolated move ``waypoints[k] -> waypoints[k + 1]`` that
    collides with the device at ``position_index`` (0-based), or None when the path is free."""
    q = np.asarray(waypoints_rad, dtype=float).reshape(-1, 6)
    if len(q) < 2:
        return None
    ok = joint_move_free(tcp_mdh, rod, q[:-1], q[1:], np.full(len(q) - 1, position_index), cell)
    bad = np.flatnonzero(~ok)
    return int(bad[0]) if len(bad) else None
