"""Scoring a model the paper's way (Section 5): register predictions rigidly onto measured
points (best-fit rotation + translation), then take the distance errors."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from multical.kinematics.transforms import apply_T, kabsch

Array = NDArray[np.float64]


@dataclass(frozen=True)
class AccuracyStats:
    mean_mm: float
    max_mm: float
    median_mm: float
    std_mm: float
    rms_mm: float
    n: int

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)

    @classmethod
    def from_errors(cls, errors_mm: Array) -> AccuracyStats:
        """Statistics of position errors (n,) in mm."""
        d = np.asarray(errors_mm, dtype=float)
        return cls(
            float(d.mean()),
            float(d.max()),
            float(np.median(d)),
            float(d.std()),
            float(np.sqrt(np.mean(d**2))),
            len(d),
        )


def registered_errors(predicted_mm: Array, measured_mm: Array) -> Array:
    """(n,) distances after the rigid registration of predicted (n, 3) onto measured (n, 3)."""
    T = kabsch(predicted_mm, measured_mm)
    return np.asarray(np.linalg.norm(apply_T(T, predicted_mm) - measured_mm, axis=1))


def accuracy(predicted_mm: Array, measured_mm: Array) -> AccuracyStats:
    """Mean / max / median / std / rms of the registered position errors, mm."""
    return AccuracyStats.from_errors(registered_errors(predicted_mm, measured_mm))
