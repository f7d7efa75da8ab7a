"""multical._lapack's dposv and dgesdd are SciPy's LAPACK wrappers, loaded without the
scipy.linalg package; the Kabsch fit's SVD through dgesdd is numpy's."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.linalg.lapack import dgesdd as scipy_dgesdd
from scipy.linalg.lapack import dposv as scipy_dposv

from multical._lapack import dgesdd, dposv
from multical.kinematics.transforms import _svd3, kabsch


def test_it_is_scipys_wrapper_not_the_fallback():
    """Loaded from the file of scipy.linalg._flapack (the fallback would be the same object as
    scipy.linalg.lapack's): the same Fortran routine, another module object."""
    assert type(dposv).__name__ == type(dgesdd).__name__ == "fortran"
    assert dposv.__doc__ == scipy_dposv.__doc__
    assert dgesdd.__doc__ == scipy_dgesdd.__doc__
    code = "import sys; import multical._lapack; print('scipy.linalg' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("m", [None, 1, 5])
def test_same_solution_bit_for_bit(m):
    rng = np.random.default_rng(7)
    J = rng.normal(size=(120, 27))
    A = J.T @ J
    b = rng.normal(size=27 if m is None else (27, m))
    c1, x1, info1 = dposv(A, b)
    c2, x2, info2 = scipy_dposv(A, b)
    assert info1 == info2 == 0
    assert np.array_equal(x1, x2) and np.array_equal(c1, c2)
    np.testing.assert_allclose(A @ x1, b, rtol=0, atol=1e-9)


def test_not_positive_definite_is_reported_in_info():
    A = np.diag([1.0, 2.0, -1.0, 3.0])
    _, _, info = dposv(A, np.ones(4))
    assert info == 3  # the leading minor of order 3 is not positive definite


def test_svd3_is_numpys_svd():
    rng = np.random.default_rng(3)
    for i in range(200):
        H = rng.normal(size=(3, 3)) * 10.0 ** rng.uniform(-3, 3)
        if i % 10 == 0:
            H[:, 2] = H[:, 0]  # rank 2
        U, s, Vt = _svd3(H)
        U2, s2, Vt2 = np.linalg.svd(H)
        np.testing.assert_allclose(s, s2, rtol=1e-13, atol=1e-13 * s2[0])
        np.testing.assert_allclose((U * s) @ Vt, H, rtol=0, atol=1e-12 * s2[0])
        # the same routine: the same singular vectors (up to round-off), signs included
        np.testing.assert_allclose(np.abs(U[:, :2] - U2[:, :2]).max(), 0.0, atol=1e-9)
        np.testing.assert_allclose(np.abs(Vt[:2] - Vt2[:2]).max(), 0.0, atol=1e-9)


def test_kabsch_recovers_a_rigid_transform():
    rng = np.random.default_rng(4)
    p = rng.normal(size=(40, 3)) * 300.0
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    t = np.array([400.0, -150.0, 20.0])
    T = kabsch(p, p @ R.T + t)
    np.testing.assert_allclose(T[:3, :3], R, rtol=0, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], t, rtol=0, atol=1e-9)
