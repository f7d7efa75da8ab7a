"""A robot: a flange MDH table plus joint limits. Immutable; evaluation scratch lives elsewhere."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from multical.kinematics.mdh import mdh_from_rows, mdh_to_rows

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Robot:
    """A serial robot in Hayati MDH form.

    mdh : (N, 5) flange model (theta_rad, d_mm, a_mm, alpha_rad, beta_rad), the TCP of this
        table is the flange centre;
    joint_limits_rad : (N, 2) lower and upper limit of each joint in the MDH joint coordinate q;
    model : a preset name such as ``"staubli_tx90"`` or a free label.
    """

    model: str
    mdh: Array
    joint_limits_rad: Array
    link_lengths_mm: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        mdh = np.asarray(self.mdh, dtype=float)
        lim = np.asarray(self.joint_limits_rad, dtype=float)
        if mdh.ndim != 2 or mdh.shape[1] != 5 or mdh.shape[0] < 1:
            raise ValueError(f"mdh has shape {mdh.shape}; expected (N, 5)")
        if lim.shape != (mdh.shape[0], 2):
            raise ValueError(
                f"joint_limits_rad has shape {lim.shape}; expected ({mdh.shape[0]}, 2)"
            )
        if np.any(lim[:, 0] >= lim[:, 1]):
            raise ValueError("joint_limits_rad: every lower limit must be below its upper limit")
        object.__setattr__(self, "mdh", mdh)
        object.__setattr__(self, "joint_limits_rad", lim)

    @property
    def n_joints(self) -> int:
        return int(self.mdh.shape[0])

    def with_mdh(self, mdh: Array) -> Robot:
        """The same robot with another (for example calibrated) flange table."""
        return Robot(self.model, mdh, self.joint_limits_rad, self.link_lengths_mm)

    def within_limits(self, q_rad: Array) -> NDArray[np.bool_]:
        """(n,) True where every joint of q_rad (n, N) is inside its limits."""
        q = np.atleast_2d(q_rad)
        lo, hi = self.joint_limits_rad[:, 0], self.joint_limits_rad[:, 1]
        return np.all((q >= lo) & (q <= hi), axis=1)

    def mdh_rows(self) -> list[dict[str, float]]:
        return mdh_to_rows(self.mdh)

    @classmethod
    def from_rows(
        cls, model: str, rows: list[dict[str, float]], joint_limits_deg: Array | None = None
    ) -> Robot:
        """From session-style rows (mm, degrees). Limits default to +-360 deg."""
        mdh = mdh_from_rows(rows)
        if joint_limits_deg is None:
            lim = np.tile([-2 * np.pi, 2 * np.pi], (mdh.shape[0], 1))
        else:
            lim = np.deg2rad(np.asarray(joint_limits_deg, dtype=float))
        return cls(model, mdh, lim)
