"""Options of the identification (:func:`multical.identify.solver.solve`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from multical.identify.initial import InitialFrame
from multical.identify.noise import NoiseModel

if TYPE_CHECKING:
    from multical.identify.compliance import CompliantModel

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SolverOptions:
    """Options of :func:`~multical.identify.solver.solve`. Tolerances are in mm of TCP motion
    (angles at 1 m)."""

    max_iterations: int = 100
    step_tol_mm: float = 1e-8
    ftol: float = 1e-10
    """Stop when the Gauss-Newton model promises less than this relative cost reduction; below
    it the cost is at its round-off floor and the step moves the TCP by well under 1 nm."""
    initial_frame: InitialFrame = "kabsch"
    noise: NoiseModel | None = None
    linear_step: bool = True
    initial_T_base_W: Array | None = None
    """Start from this device pose instead of the initial-frame fit (multi-start)."""
    compliance: CompliantModel | None = None
    """Identify joint compliance (and rod sag) too: its unknowns follow the MDH errors."""
