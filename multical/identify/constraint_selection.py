"""Choosing a point-constraint calibration's setting by cross-validation on its own readings.

A setting is a dict of keyword arguments of
:func:`~multical.identify.constraints.calibrate_constraints` (``ridge_mm``, ``robust``, ...).
Each fold's model is fitted on the other readings and predicts the held-out ones; a held-out
reading scores the distance, mm, of its predicted ball centre from the fold model's fitted
socket (:func:`cv_score_mm`). The setting of lowest mean wins (:func:`select_setting`).

Two ways to split, both per placement and socket, so every fold keeps every socket:

- ``"random"`` (:func:`random_folds`): every ``n_folds``-th reading of each group after a
  seeded shuffle. The held-out readings lie among the training ones: this measures
  interpolation, and a free fit that bends its poorly observed errors to the placement's
  region scores best.
- ``"joint-space"`` (:func:`joint_space_folds`): each group's readings are clustered in joint
  space (k-means on ``(cos q, sin q)``, ``n_folds`` clusters) and a fold holds out one cluster
  per group. The held-out configurations lie in a region the fold's model never saw, as a new
  placement's do, so the score sees what poorly observed errors cost away from the training
  data. With one placement, this is what picks a ridge toward nominal
  (docs/realdata.md, "Kinova Gen3 lite").

Clustering depends on its seed, so :func:`select_setting` averages the score over several
seeds (repeated cross-validation). On noise-free data a correct model predicts every held-out
reading exactly and any ridge only adds bias, so the free fit is chosen and recovers the truth.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from multical.identify.constraints import calibrate_constraints
from multical.measurement.constraints import ConstraintSession
from multical.measurement.errors import InputError

Folds = Literal["random", "joint-space"]

SETTINGS: dict[str, dict[str, Any]] = {
    "plain": {},
    "huber": {"robust": "huber"},
    "ridge 30 mm": {"ridge_mm": 30.0},
    "ridge 10 mm": {"ridge_mm": 10.0},
    "ridge 5 mm": {"ridge_mm": 5.0},
    "ridge 3 mm": {"ridge_mm": 3.0},
    "ridge 1 mm": {"ridge_mm": 1.0},
    "ridge 5 mm + huber": {"ridge_mm": 5.0, "robust": "huber"},
}
"""The candidate settings ``multical calibrate`` and ``bench/gen3lite.py`` choose among."""
IntArray = NDArray[np.int64]
KMEANS_ITERATIONS = 100

__all__ = [
    "Selection",
    "cv_score_mm",
    "joint_space_folds",
    "random_folds",
    "select_setting",
]


def _groups(session: ConstraintSession) -> list[IntArray]:
    """Reading indices of each (placement, socket) group that has readings."""
    out = []
    for j in range(len(session.placements)):
        for k in np.unique(session.socket_index):
            rows = np.flatnonzero((session.placement_index == j) & (session.socket_index == k))
            if rows.size:
                out.append(rows.astype(np.int64))
    return out


def _check_folds(session: ConstraintSession, n_folds: int) -> None:
    if not (isinstance(n_folds, int) and n_folds >= 2):
        raise InputError("n_folds", f"is {n_folds!r}; expected an integer >= 2")
    small = min(len(g) for g in _groups(session))
    if small <= n_folds:
        raise InputError(
            "n_folds",
            f"is {n_folds}; a placement's socket has only {small} readings, and every fold "
            "must keep some of each: use fewer folds",
        )


def random_folds(session: ConstraintSession, n_folds: int = 5, seed: int = 0) -> list[IntArray]:
    """Held-out index sets: each fold takes every ``n_folds``-th reading of each placement's
    socket after a seeded shuffle."""
    _check_folds(session, n_folds)
    rng = np.random.default_rng(seed)
    out: list[list[int]] = [[] for _ in range(n_folds)]
    for rows in _groups(session):
        for f, i in enumerate(rng.permutation(rows)):
            out[f % n_folds].append(int(i))
    return [np.array(sorted(f), dtype=np.int64) for f in out]


def _kmeans(X: NDArray[np.float64], k: int, rng: np.random.Generator) -> IntArray:
    """Labels (n,) of k non-empty clusters of the rows of X (Lloyd's, k-means++ start)."""
    centres = [X[rng.integers(len(X))]]
    for _ in range(1, k):
        d2 = np.min([np.sum((X - c) ** 2, axis=1) for c in centres], axis=0)
        centres.append(X[rng.choice(len(X), p=d2 / d2.sum())] if d2.sum() > 0 else X[0])
    C = np.array(centres)
    labels = np.zeros(len(X), dtype=np.int64)
    for it in range(KMEANS_ITERATIONS):
        d2 = np.sum((X[:, None, :] - C[None, :, :]) ** 2, axis=2)
        new = np.argmin(d2, axis=1).astype(np.int64)
        for j in range(k):  # an empty cluster takes the point farthest from its centre
            if not np.any(new == j):
                far = int(np.argmax(d2[np.arange(len(X)), new]))
                new[far] = j
        if it > 0 and np.array_equal(new, labels):
            break
        labels = new
        C = np.stack([X[labels == j].mean(axis=0) for j in range(k)])
    return labels


def joint_space_folds(
    session: ConstraintSession, n_folds: int = 5, seed: int = 0
) -> list[IntArray]:
    """Held-out index sets: each placement's socket's readings in ``n_folds`` k-means clusters
    of ``(cos q, sin q)`` (seeded); fold f holds out cluster f of every group."""
    _check_folds(session, n_folds)
    rng = np.random.default_rng(seed)
    out: list[list[int]] = [[] for _ in range(n_folds)]
    for rows in _groups(session):
        q = session.joints_rad[rows]
        labels = _kmeans(np.hstack([np.cos(q), np.sin(q)]), n_folds, rng)
        for f in range(n_folds):
            out[f] += rows[labels == f].tolist()
    return [np.array(sorted(f), dtype=np.int64) for f in out]


def cv_score_mm(
    session: ConstraintSession, setting: Mapping[str, Any], folds: Sequence[IntArray]
) -> float:
    """Mean distance, mm, of the held-out readings' predicted balls from their sockets as
    fitted by each fold's model (trained on the other readings with ``setting``)."""
    d = []
    for test in folds:
        train = np.setdiff1d(np.arange(session.n_readings), test)
        res = calibrate_constraints(session.subset(train), **setting)
        for j, name in enumerate(session.placements):
            rows = test[session.placement_index[test] == j]
            if rows.size == 0:
                continue
            pred = res.predict_base_mm(session.joints_rad[rows])
            sock = res.socket_base_mm(name, session.socket_index[rows])
            d.append(np.linalg.norm(pred - sock, axis=1))
    return float(np.concatenate(d).mean())


@dataclass(frozen=True)
class Selection:
    """The chosen setting's name and every setting's CV score (mm, mean over seeds)."""

    chosen: str
    scores_mm: dict[str, float]
    folds: Folds
    n_folds: int
    seeds: tuple[int, ...]


def select_setting(
    session: ConstraintSession,
    settings: Mapping[str, Mapping[str, Any]],
    *,
    folds: Folds = "joint-space",
    n_folds: int = 5,
    seeds: Sequence[int] = (0, 1, 2, 3, 4),
    on_score: Callable[[], None] | None = None,
) -> Selection:
    """The setting of ``settings`` ({name: calibrate_constraints keywords}) of lowest
    cross-validation score (module doc), averaged over the fold seeds ``seeds``; ties go to
    the earlier setting. ``on_score`` is called after each setting's score on one seed's
    folds (``len(settings) * len(seeds)`` calls: a progress bar's steps)."""
    if folds not in ("random", "joint-space"):
        raise InputError("folds", f"is {folds!r}; expected 'random' or 'joint-space'")
    if not settings:
        raise InputError("settings", "is empty; give at least one setting")
    if not seeds:
        raise InputError("seeds", "is empty; give at least one seed")
    make = joint_space_folds if folds == "joint-space" else random_folds
    fold_sets = [make(session, n_folds, int(s)) for s in seeds]

    def score(setting: Mapping[str, Any], folds_of_seed: list[IntArray]) -> float:
        value = cv_score_mm(session, setting, folds_of_seed)
        if on_score is not None:
            on_score()
        return value

    scores = {
        name: float(np.mean([score(st, f) for f in fold_sets])) for name, st in settings.items()
    }
    chosen = min(scores, key=lambda n: scores[n])
    return Selection(chosen, scores, folds, n_folds, tuple(int(s) for s in seeds))
