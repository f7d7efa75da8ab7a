"""Levenberg-Marquardt for the identifications that evaluate a full Jacobian at every step.

The tracker (``identify.tracker``) and point-constraint (``identify.constraints``)
identifications share this loop; each supplies its own evaluation (the weighted residual and
the Jacobian in scaled unknowns) and its own retraction (how a step moves the state: rotations
stay rotations). The five-position solve (``identify.solver``) keeps its own loop: it freezes
the Jacobian between re-linearisations, which is what makes it fast, and that needs the
predicted-decrease bookkeeping this simple loop does without.

Damping is Marquardt's (the normal matrix's diagonal, floored relative to its largest entry
so a column the data barely see still gets damped); the damping falls by 3 on a decrease and
rises by 4 on an increase. Convergence: a scaled step below ``step_tol`` or a relative decrease
below ``ftol``; after a rejected step, a step below ``step_tol`` or damping above 1e12 means no
further decrease is possible.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
State = TypeVar("State")
Extra = TypeVar("Extra")

FTOL = 1e-15  # relative decrease of the cost below which a step counts as converged
STEP_TOL = 1e-10  # largest scaled step (mm, or mm-equivalent) counted as converged


@dataclass
class Outcome(Generic[State, Extra]):
    """The converged state, what its evaluation returned, and how the loop ended."""

    state: State
    extra: Extra  # the evaluation's first value at ``state`` (the unweighted residual, say)
    residual: Array  # weighted residual at ``state``
    jacobian: Array  # its Jacobian in scaled (and reduced) unknowns
    iterations: int
    success: bool
    message: str


def levenberg_marquardt(
    evaluate: Callable[[State], tuple[Extra, Array, Array]],
    step: Callable[[State, Array], tuple[State, float]],
    state: State,
    max_iterations: int,
    *,
    ftol: float = FTOL,
    step_tol: float = STEP_TOL,
) -> Outcome[State, Extra]:
    """Minimise ``|r(state)|^2``.

    evaluate(state) -> (extra, r, J): the weighted residual r (m,) and its Jacobian J (m, p)
    in the unknowns the step is taken in; step(state, z) -> (trial state, size of z in the
    units ``step_tol`` is in).
    """
    extra, r, J = evaluate(state)
    cost = float(r @ r)
    lam = 1e-4
    success, message, it = False, "iteration limit reached", 0
    for it in range(1, max_iterations + 1):  # noqa: B007 (reported)
        A, g = J.T @ J, J.T @ r
        d = A.diagonal()
        diag = np.maximum(d, 1e-12 * max(float(d.max(initial=0.0)), 1e-300))
        try:
            z = np.asarray(-np.linalg.solve(A + lam * np.diag(diag), g), dtype=float)
        except np.linalg.LinAlgError:
            lam *= 10
            continue
        trial, size = step(state, z)
        extra_t, r_t, J_t = evaluate(trial)
        cost_t = float(r_t @ r_t)
        if cost_t <= cost:
            decrease = cost - cost_t
            state, extra, r, J, cost = trial, extra_t, r_t, J_t, cost_t
            lam = max(lam / 3, 1e-12)
            if size < step_tol or decrease <= ftol * max(cost, 1e-300):
                success, message = True, "converged: step below tolerance"
                break
        else:
            lam *= 4
            if size < step_tol or lam > 1e12:
                success, message = True, "converged: no further decrease possible"
                break
    return Outcome(state, extra, r, J, it, success, message)
