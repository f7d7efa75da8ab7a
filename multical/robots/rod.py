"""The MultiCal measuring rod (digest Eq. 1) and the TCP model it makes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from multical.kinematics.mdh import A, D

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Rod:
    """Two straight segments (l1_mm, l2_mm) at included angle gamma_deg, ending in the ball.

    The ball centre (the TCP) in the flange frame is ``(l2 sin(gamma), 0, l1 - l2 cos(gamma))``.
    """

    l1_mm: float
    l2_mm: float
    gamma_deg: float

    @property
    def tcp_flange_mm(self) -> Array:
        """(3,) ball centre in the flange frame, mm (Eq. 1)."""
        g = np.deg2rad(self.gamma_deg)
        return np.array([self.l2_mm * np.sin(g), 0.0, self.l1_mm - self.l2_mm * np.cos(g)])

    def tcp_mdh(self, flange_mdh: Array) -> Array:
        """The TCP model: the flange table with x_tool added to the last ``a``, z_tool to its ``d``.

        flange_mdh : (N, 5) -> (N, 5). This fold is the project's convention (design.md,
        Table 2 of the paper). It equals the rod placed in the flange frame when the last link
        has alpha_N = beta_N = 0, as the TX90 and usual 6R flanges do; with a tilted last link
        it places the rod in the frame before ``Rx(alpha_N) Ry(beta_N)``, which then never move
        the ball (so they are not identified).
        """
        x_tool, _, z_tool = self.tcp_flange_mm
        m = np.array(flange_mdh, dtype=float, copy=True)
        m[-1, A] += x_tool
        m[-1, D] += z_tool
        return m

    def flange_mdh(self, tcp_mdh: Array) -> Array:
        """Inverse of :meth:`tcp_mdh`."""
        x_tool, _, z_tool = self.tcp_flange_mm
        m = np.array(tcp_mdh, dtype=float, copy=True)
        m[-1, A] -= x_tool
        m[-1, D] -= z_tool
        return m
