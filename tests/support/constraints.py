"""A simulated point-constraint session for the tests: the TX90 with MDH errors on links 1-5,
a ball off the flange axis, a two-socket fixture (sockets 50 mm apart) set down at three
placements, and the ball seated with a small error (``noise_mm`` per axis)."""

from __future__ import annotations

from typing import Any

import numpy as np

from multical.identify.constraints import ball_in_base_mm
from multical.identify.parameters import error_names
from multical.kinematics.mdh import tcp_jacobian
from multical.robots.presets import preset

SOCKETS_X_MM = np.array([0.0, 50.0])
TOOL_TRUE_MM = np.array([30.0, -12.0, 150.0])
TOOL_START_MM = np.array([29.0, -11.0, 151.5])
CENTRES_RAD = np.array([[0.3, -0.6, 1.2, 0.2, 0.8, 0.1], [-0.5, -0.3, 1.6, -0.4, 0.6, 0.3],
                        [0.9, -0.8, 1.0, 0.5, 1.0, -0.2]])  # fmt: skip
"""Each placement's joints about which its readings are drawn, rad."""
PLACEMENTS = ("front", "left", "right-high")
NOISE_MM = 0.01
N_PER_SOCKET = 8  # 6 kept, 2 held out: 36 identify, 12 held out


def ik_to_ball(mdh: np.ndarray, tool: np.ndarray, q0: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Joints (N,) rad near q0 putting the ball (``tool`` (3,) in frame N, mm) of the robot
    ``mdh`` (N, 5) at ``target`` (3,) base frame, mm (Gauss-Newton, minimum-norm steps)."""
    q = q0.copy()
    aug_tool = [np.arctan2(tool[1], tool[0]), tool[2], np.hypot(tool[0], tool[1]), 0.0, 0.0]
    aug = np.vstack([mdh, aug_tool])
    for _ in range(50):
        p, J = tcp_jacobian(aug, np.append(q, 0.0)[None])
        r = target - p[0]
        if np.linalg.norm(r) < 1e-12:
            break
        q += np.linalg.lstsq(J[0][:, 0 : 5 * len(q) : 5], r, rcond=None)[0]
    assert np.linalg.norm(ball_in_base_mm(mdh, tool, q[None])[0] - target) < 1e-9
    return q


def true_mdh(seed: int = 3) -> np.ndarray:
    """(6, 5) the simulated robot: the TX90 with errors on links 1-5, mm / rad."""
    rng = np.random.default_rng(seed)
    robot = preset("staubli_tx90")
    e = np.zeros(30)
    for i, name in enumerate(error_names(6)[:25]):
        e[i] = rng.normal(0, 1e-3) if name.startswith(("dtheta", "dalpha", "dbeta")) else (
            rng.normal(0, 0.3))  # fmt: skip
    return (robot.mdh.ravel() + e).reshape(6, 5)


def simulated_document(
    n_per_socket: int = N_PER_SOCKET, noise_mm: float = NOISE_MM, seed: int = 3
) -> dict[str, Any]:
    """A multical.session/2 point-constraint session of a TX90 with errors (module doc)."""
    truth = true_mdh(seed)
    rng = np.random.default_rng(seed + 1)
    groups = []
    for name, qc in zip(PLACEMENTS, CENTRES_RAD, strict=True):
        c = ball_in_base_mm(truth, TOOL_TRUE_MM, qc[None])[0]
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        readings = []
        for _ in range(n_per_socket):  # the sockets taken in turn, as by hand
            for k, x in enumerate(SOCKETS_X_MM):
                target = c + x * u + rng.normal(0, noise_mm, 3)
                q = ik_to_ball(truth, TOOL_TRUE_MM, qc + rng.uniform(-0.5, 0.5, 6), target)
                readings.append({"socket": k, "joints_deg": np.rad2deg(q).round(10).tolist()})
        groups.append({"name": name, "readings": readings})
    return {
        "format": "multical.session/2",
        "robot": {"model": "staubli_tx90"},
        "constraints": {"kind": "point-constraints", "sockets_x_mm": SOCKETS_X_MM.tolist(),
                        "tool_frameN_mm": TOOL_START_MM.tolist(), "placements": groups},
    }  # fmt: skip
