"""The optional compiled kernel of the identification (``multical/_kernel.c``), wrapped.

``multical._kernel`` is a small C extension that setuptools builds at install (``setup.py``,
``optional=True``): the geometric, unweighted, full-rank identification's whole iteration
(the linearised step, Levenberg-Marquardt, the FK and TCP Jacobian of every evaluation) in
one call, the same algorithm as the numpy path of :func:`multical.identify.solver.solve`.
At the 40 readings of a session that path is several hundred numpy calls whose overhead,
not their arithmetic, is the cost (docs/benchmarks.md, issue 20 item 4).

Where the extension is absent (no compiler at install, a source checkout never installed)
:func:`available` is False and the solver runs its numpy path, which gives the same answers
(``tests/identify/test_kernel.py`` checks the two against each other). Set
``MULTICAL_KERNEL=0`` to take the numpy path even where the kernel is built.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Iterator
from contextlib import contextmanager
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from multical.identify.solver import SolverOptions

Array = NDArray[np.float64]

_kernel: ModuleType | None
try:  # by name: an extension module without a stub, typed as a module
    _kernel = importlib.import_module("multical._kernel")
except ImportError:  # not built here: the numpy path
    _kernel = None

MAX_LINKS = 64
"""The kernel's largest chain (its per-link scratch is on the stack)."""

_enabled = _kernel is not None and os.environ.get("MULTICAL_KERNEL", "1") != "0"


def built() -> bool:
    """Whether the compiled kernel is built (importable) here."""
    return _kernel is not None


def available() -> bool:
    """Whether the compiled kernel is built and enabled (``MULTICAL_KERNEL`` is not ``0``)."""
    return _enabled


@contextmanager
def enabled(on: bool) -> Iterator[None]:
    """Inside the block, the kernel on (where built) or off (the numpy path), for every
    thread: for tests and benchmarks that compare the two."""
    global _enabled
    before = _enabled
    _enabled = on and _kernel is not None
    try:
        yield
    finally:
        _enabled = before


def tcp_jacobian(
    mdh: Array, cq: Array, sq: Array, sel: NDArray[np.intp], tcp: Array, J: Array | None
) -> None:
    """TCP (n, 3) of the table mdh (N, 5) at the joints whose cosines and sines are cq, sq
    (n, N), into ``tcp``; if J (3n, ld) is given, d TCP / d (the flat MDH parameters ``sel``
    (k,)) into its first k columns. Every array C-contiguous float64 (``sel`` int64), as
    :mod:`~multical.identify.solver` makes them."""
    assert _kernel is not None
    n, N = cq.shape
    ld = len(sel) if J is None else J.shape[1]
    _kernel.tcp_jacobian(n, N, len(sel), ld, mdh, cq, sq, sel, tcp, J)


def solve(
    mdh0: Array,
    cq: Array,
    sq: Array,
    p_W: Array,
    sel: NDArray[np.intp],
    step_scale: Array,
    e: Array,
    R: Array,
    t: Array,
    tcp: Array,
    J: Array,
    A: Array,
    raw: Array,
    opt: SolverOptions,
) -> tuple[int, int, int, int] | None:
    """The iteration of :func:`multical.identify.solver.solve` from the start (R, t) with the
    nominal TCP ``tcp`` and error columns of ``J``; writes the solution into e, R, t, tcp, J
    (the last Jacobian), A (its normal matrix) and raw (the residual). Returns (iterations,
    FK evaluations, Jacobian evaluations, message code), or None where the linearised step's
    normal matrix is singular (the numpy path handles that)."""
    assert _kernel is not None
    n, N = cq.shape
    status, iterations, n_fk, n_jac, message = _kernel.solve(
        n,
        N,
        len(sel),
        opt.max_iterations,
        opt.linear_step,
        opt.step_tol_mm,
        opt.ftol,
        mdh0,
        cq,
        sq,
        p_W,
        sel,
        step_scale,
        e,
        R,
        t,
        tcp,
        J,
        A,
        raw,
    )
    return None if status != 0 else (iterations, n_fk, n_jac, message)
