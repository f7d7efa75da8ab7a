"""A simulated laser-tracker session for the service's tests: the cell's TX90 with MDH
errors on links 1-5, a target off the flange axis, the instrument frame somewhere in the
cell, 0.01 mm of tracker noise."""

from __future__ import annotations

from typing import Any

import numpy as np

from multical.identify.parameters import error_names
from multical.identify.tracker import target_in_base_mm
from multical.kinematics.transforms import exp_so3, make_T
from multical.robots.presets import preset

TARGET_FRAME6_MM = np.array([35.0, -20.0, 95.0])  # off the flange axis
T_I_BASE = make_T(exp_so3([0.3, -0.2, 1.0]), [1500.0, -3000.0, 200.0])
NOISE_MM = 0.01
N_POINTS = 60  # 45 identify, 15 held out


def simulated_document(n: int = N_POINTS, seed: int = 3) -> dict[str, Any]:
    """A multical.session/2 tracker session of a TX90 with errors (module doc)."""
    rng = np.random.default_rng(seed)
    robot = preset("staubli_tx90")
    e = np.zeros(30)
    for i, name in enumerate(error_names(6)[:25]):  # links 1-5
        e[i] = (
            rng.normal(0, 1e-3)
            if name.startswith(("dtheta", "dalpha", "dbeta"))
            else (rng.normal(0, 0.3))
        )
    mdh_true = (robot.mdh.ravel() + e).reshape(6, 5)
    lo, hi = robot.joint_limits_rad[:, 0], robot.joint_limits_rad[:, 1]
    q = lo + (hi - lo) * rng.uniform(0.15, 0.85, (n, 6))
    f = target_in_base_mm(mdh_true, TARGET_FRAME6_MM, q)
    m = f @ T_I_BASE[:3, :3].T + T_I_BASE[:3, 3] + rng.normal(0, NOISE_MM, (n, 3))
    points = [
        {"joints_deg": np.rad2deg(qi).round(9).tolist(), "position_mm": mi.round(6).tolist()}
        for qi, mi in zip(q, m, strict=True)
    ]
    return {
        "format": "multical.session/2",
        "robot": {"model": "staubli_tx90"},
        "tracker": {"instrument": "simulated tracker", "target_offset_mm": [30.0, -15.0, 90.0],
                    "points": points},
    }  # fmt: skip
