"""Pieces of the solver that have a slower, obvious equivalent: checked against it."""

from __future__ import annotations

import numpy as np
import pytest

from multical.identify.design import pose_columns
from multical.identify.solver import (
    MIN_LEVER_MM,
    _middle_eigenvalue,
    _set_pose_columns,
    unobservable_rotation_axes,
)


def svd_blind_axes(p_W: np.ndarray) -> np.ndarray:
    """The definition: principal axes whose two other spreads are both below the limit."""
    centred = p_W - p_W.mean(axis=0)
    _, sv, Vt = np.linalg.svd(centred, full_matrices=False)
    rms = np.zeros(3)
    rms[: sv.size] = sv / np.sqrt(len(p_W))
    axes = np.zeros((3, 3))
    axes[: Vt.shape[0]] = Vt
    return axes[[i for i in range(3) if max(rms[j] for j in range(3) if j != i) < MIN_LEVER_MM]]


def test_middle_eigenvalue_matches_eigvalsh():
    rng = np.random.default_rng(0)
    for i in range(2000):
        M = rng.normal(size=(3, 3)) * rng.uniform(0.01, 500.0, 3)
        S = M @ M.T
        if i % 5 == 0:  # repeated and zero eigenvalues
            S = np.diag(rng.choice([0.0, 1.0, 4.0], 3))
        lam = np.linalg.eigvalsh(S)
        assert abs(_middle_eigenvalue(S) - lam[1]) <= 1e-8 * max(lam[2], 1e-300)


@pytest.mark.parametrize("width_mm", [0.0, 0.5, 0.99, 1.0, 1.01, 1.05, 1.1, 1.2, 5.0, 300.0])
@pytest.mark.parametrize("length_mm", [0.5, 400.0, 3000.0])
def test_blind_axes_screen_gives_the_svd_answer(width_mm, length_mm):
    """Readings along a line of some length with a second spread of some width (RMS), around
    the 1 mm limit where the closed-form screen hands over to the SVD."""
    rng = np.random.default_rng(int(width_mm * 100 + length_mm))
    n = 40
    u = rng.normal(size=(n, 3))
    u -= u.mean(axis=0)
    u, _ = np.linalg.qr(u)  # orthonormal columns: exact RMS spreads below
    spreads = np.array([length_mm, width_mm, 0.1 * width_mm]) * np.sqrt(n)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    p_W = (u * spreads) @ R.T + rng.normal(size=3) * 1000.0
    np.testing.assert_allclose(
        np.abs(unobservable_rotation_axes(p_W)), np.abs(svd_blind_axes(p_W)), atol=1e-9
    )


def test_pose_columns_by_skew_gemm_equal_the_entrywise_ones():
    rng = np.random.default_rng(1)
    w = rng.normal(size=(40, 3)) * 500.0
    J = np.full((40, 3, 10), np.nan)
    _set_pose_columns(J, w)
    np.testing.assert_array_equal(J[:, :, 4:], pose_columns(w))
