"""multical._lapack.dposv is SciPy's LAPACK dposv, loaded without the scipy.linalg package."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.linalg.lapack import dposv as scipy_dposv

from multical._lapack import dposv


def test_it_is_scipys_wrapper_not_the_fallback():
    """Loaded from the file of scipy.linalg._flapack (the fallback would be the same object as
    scipy.linalg.lapack's): the same Fortran routine, another module object."""
    assert type(dposv).__name__ == "fortran"
    assert dposv.__doc__ == scipy_dposv.__doc__
    out = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from multical._lapack import dposv; print('scipy.linalg' in sys.modules)",
        ],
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
