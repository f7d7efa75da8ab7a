"""A greedy D-optimal choice of configurations from a random pool: the study's stand-in for
the planning issue's DETMAX (Mitchell 1974), kept here so the studies do not depend on it.

Greedy forward selection maximises ``log det(sum_i J_i^T J_i)`` of the identification
Jacobian (scaled by :func:`multical.identify.parameters.physical_scale`, angles at 1 m), i.e.
the paper's O1 for a fixed count; DETMAX adds exchange passes on top of such a start.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from multical.identify.design import design_jacobian as _design_jacobian
from multical.kinematics.transforms import apply_T
from multical.robots.model import Robot
from multical.simulate.session import reach_datum

Array = NDArray[np.float64]


def design_jacobian(tcp_mdh: Array, q_rad: Array, w_base_mm: Array) -> Array:
    """(n, 3, k + 6) scaled identification Jacobian of point readings: the default errors of
    ``tcp_mdh`` (N, 5) at joints q_rad (n, N), then the pose of the measuring frame, whose
    points sit at ``w_base_mm`` (n, 3) (``R p_W``, base axes, mm)."""
    return _design_jacobian(tcp_mdh, q_rad, w_base_mm=w_base_mm)


def greedy_d_optimal(J: Array, count: int, ridge: float = 1e-9) -> NDArray[np.int64]:
    """Indices of ``count`` rows of J (n, 3, p) chosen greedily for the largest det(J^T J)."""
    if count > J.shape[0]:
        raise ValueError(f"count is {count}; the pool has only {J.shape[0]} configurations")
    p = J.shape[-1]
    A = ridge * np.eye(p)
    chosen: list[int] = []
    free = np.ones(J.shape[0], dtype=bool)
    for _ in range(count):
        M = np.einsum("nij,jk,nlk->nil", J, np.linalg.inv(A), J)
        gain = np.linalg.slogdet(np.eye(3) + M)[1]
        gain[~free] = -np.inf
        i = int(np.argmax(gain))
        chosen.append(i)
        free[i] = False
        A = A + J[i].T @ J[i]
    return np.array(chosen, dtype=np.int64)


def multical_plan(
    robot: Robot,
    tcp_mdh: Array,
    fixture_W_mm: Array,
    T_base_W: Array,
    count: int,
    rng: np.random.Generator,
    pool_per_position: int = 40,
) -> tuple[Array, NDArray[np.int64]]:
    """``count`` configurations (count, N) and their 0-based positions, chosen greedily from a
    random pool of ``pool_per_position`` configurations per mounting position."""
    table_z = float(apply_T(T_base_W, fixture_W_mm)[:, 2].min())
    qs, idx = [], []
    for j, P in enumerate(fixture_W_mm):
        qs.append(
            reach_datum(robot, tcp_mdh, apply_T(T_base_W, P), pool_per_position, rng, table_z)
        )
        idx += [j] * pool_per_position
    pool, pos = np.vstack(qs), np.array(idx, dtype=np.int64)
    w = apply_T(T_base_W, fixture_W_mm[pos]) - T_base_W[:3, 3]
    sel = greedy_d_optimal(design_jacobian(tcp_mdh, pool, w), count)
    return pool[sel], pos[sel]
