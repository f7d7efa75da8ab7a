"""LAPACK's ``dposv`` (SciPy's wrapper) without importing :mod:`scipy.linalg`.

Why: ``import scipy.linalg`` runs the whole package's ``__init__`` (every decomposition, the
array-API layer, which walks every numpy submodule: ``numpy.f2py``, ``numpy.testing``,
``numpy.ma``, ...): ~0.3 s of CPU here, more than half of a ``multical calibrate`` run, which
needs one LAPACK routine from it. SciPy's Fortran wrapper ``scipy.linalg._flapack`` is an
extension module that needs only numpy; it is loaded here from its file, under its own name,
without the package around it (and without entering ``sys.modules``: a later
``import scipy.linalg`` loads it as usual). If that fails (a SciPy laid out differently), the
public ``scipy.linalg.lapack.dposv`` is used: slower to import, the same routine.

``tests/cli/test_startup.py`` checks that ``multical calibrate`` does not import
``scipy.linalg``, and ``tests/identify/test_lapack.py`` that this ``dposv`` is SciPy's.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["dposv"]


def _flapack_dposv() -> Callable[..., Any] | None:
    """``dposv`` from the file of ``scipy.linalg._flapack``, or None if it is not found."""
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
    return getattr(module, "dposv", None)


def _load() -> Callable[..., Any]:
    try:
        found = _flapack_dposv()
    except (ImportError, OSError):
        found = None
    if found is not None:
        return found
    from scipy.linalg.lapack import dposv as public

    return public


dposv: Callable[..., Any] = _load()
"""``dposv(a, b, lower=0, overwrite_a=0, overwrite_b=0) -> (c, x, info)``: solve ``a x = b``
for symmetric positive definite ``a`` by its Cholesky factor (``scipy.linalg.lapack.dposv``)."""
