"""Noise model of a MultiCal session and the whitening it implies for weighted least squares.

Three independent sources, each a standard deviation:

- ``sensor_mm``: each displacement sensor reading (iid per axis and reading);
- ``encoder_rad``: each recorded joint angle; moves the TCP by ``J_q dq``;
- ``datum_mm``: the device's datum for one mounting (fixture repeatability, 17 um mean in the
  paper). It is shared by every reading of that mounting, so it correlates them.

The covariance of the stacked residual (3n,) is block-diagonal by mounting position:
``sensor^2 I + datum^2 (same-mounting ones) (x) I_3 + blockdiag(encoder^2 J_q J_q^T)``.
Whitening with its Cholesky factor makes the weighted problem's covariance the Cramer-Rao
bound ``(J^T Sigma^-1 J)^-1`` for Gaussian noise.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class NoiseModel:
    sensor_mm: float = 0.003
    encoder_rad: float = 0.0
    datum_mm: float = 0.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"noise.{name} is {value}; expected a finite value >= 0")
        if self.sensor_mm == 0 and self.encoder_rad == 0 and self.datum_mm == 0:
            raise ValueError("noise: at least one of sensor_mm, encoder_rad, datum_mm must be > 0")

    def covariance(self, position_index: NDArray[np.int64], J_q: Array | None) -> Array:
        """(3n, 3n) residual covariance, mm^2.

        position_index : (n,) mounting of each reading; J_q : (n, 3, N) joint Jacobian, mm/rad.
        """
        n = len(position_index)
        same = (position_index[:, None] == position_index[None, :]).astype(float)
        S = self.sensor_mm**2 * np.eye(3 * n) + self.datum_mm**2 * np.kron(same, np.eye(3))
        if self.encoder_rad > 0 and J_q is not None:
            blocks = self.encoder_rad**2 * np.einsum("nij,nkj->nik", J_q, J_q)
            for i in range(n):
                S[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] += blocks[i]
        return S

    def whitening(self, position_index: NDArray[np.int64], J_q: Array | None) -> Array:
        """(3n, 3n) matrix W with ``W Sigma W^T = I`` (the inverse Cholesky factor)."""
        # Imported here: only a weighted fit whitens, and scipy.linalg costs ~0.2 s to import
        # (`multical calibrate` imports no scipy.linalg: tests/cli/test_startup.py).
        from scipy.linalg import cholesky, solve_triangular

        L = cholesky(self.covariance(position_index, J_q), lower=True)
        return solve_triangular(L, np.eye(L.shape[0]), lower=True)
