"""LAPACK's ``dposv`` and ``dgesdd`` (SciPy's wrappers) without importing :mod:`scipy.linalg`.

Why: ``import scipy.linalg`` runs the whole package's ``__init__`` (every decomposition, the
array-API layer, which walks every numpy submodule: ``numpy.f2py``, ``numpy.testing``,
``numpy.ma``, ...): ~0.3 s of CPU here, more than half of a ``multical calibrate`` run, which
needs two LAPACK routines from it (and ``np.linalg.svd``'s Python wrapper costs ~10 us more
than its 3 x 3 SVD, the Kabsch fit's). SciPy's Fortran wrapper ``scipy.linalg._flapack`` is an
extension module that needs only numpy; it is loaded here from its file, under its own name,
without the package around it (and without entering ``sys.modules``: a later
``import scipy.linalg`` loads it as usual). If that fails (a SciPy laid out differently), the
public ``scipy.linalg.lapack`` routines are used: slower to import, the same routines.

``tests/cli/test_startup.py`` checks that ``multical calibrate`` does not import
``scipy.linalg``, and ``tests/identify/test_lapack.py`` that these are SciPy's.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

__all__ = ["dgesdd", "dposv"]


def _flapack() -> ModuleType | None:
    """``scipy.linalg._flapack`` loaded from its file, or None if it is not found."""
    # importlib.util.find_spec("scipy.linalg._flapack") would import scipy.linalg first;
    # `import scipy` alone is a few ms (its __init__ imports no subpackage).
    import scipy

    folder = Path(scipy.__file__).parent / "linalg"
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = folder / f"_flapack{suffix}"
        if path.is_file():
            break
    else:
        return None
    name = "scipy.linalg._flapack"
    loader = importlib.machinery.ExtensionFileLoader(name, str(path))
    spec = importlib.util.spec_from_file_location(name, path, loader=loader)
    if spec is None:
        return None
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


def _load(name: str) -> Callable[..., Any]:
    found = getattr(_module, name, None)
    if found is not None:
        return found
    from scipy.linalg import lapack

    return getattr(lapack, name)


try:
    _module = _flapack()
except (ImportError, OSError):
    _module = None

dposv: Callable[..., Any] = _load("dposv")
"""``dposv(a, b, lower=0, overwrite_a=0, overwrite_b=0) -> (c, x, info)``: solve ``a x = b``
for symmetric positive definite ``a`` by its Cholesky factor (``scipy.linalg.lapack.dposv``)."""

dgesdd: Callable[..., Any] = _load("dgesdd")
"""``dgesdd(a, compute_uv=1, full_matrices=1, lwork=..., overwrite_a=0) -> (u, s, vt, info)``:
the SVD by divide and conquer (``scipy.linalg.lapack.dgesdd``; numpy's ``svd`` calls the same
LAPACK routine)."""
