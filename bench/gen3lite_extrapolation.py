"""Why a Kinova Gen3 lite model trained on ``front`` alone extrapolates badly to
``right-high``, and what the training data alone can do about it (docs/realdata.md).

Prints, for ``mukca_gen3lite_franzese2025`` (dinova_2), MUKCa's metric on every placement:

1. Each error's standard error, mm (angles as arc at 1 m), from ``front`` alone and from all
   three placements pooled (free fit): which errors ``front`` cannot see.
2. MUKCa's own regulariser (``calibrate_fk/parameter_optimizer.py``: weight 1e-4 on the squared
   change of every joint origin's xyz, m, and rpy, rad, beside the per-placement mean squared
   spread, m^2) as a ridge: ``ridge_mm = 1 / sqrt(1e-4 n)`` for n readings of one placement.
3. Identifying only the well-observed errors: drop the error of largest standard error until
   every one is below a threshold, each threshold scored by joint-space cross-validation
   (the selection re-run inside every fold).
4. How a single joint-space fold draw chooses the ridge (folds 3-8, seeds 0-2): the
   choice's spread, against the mean over seeds the bench uses.

Run: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/gen3lite_extrapolation.py [--data DIR]``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from multical.identify.constraint_selection import cv_score_mm, joint_space_folds
from multical.identify.constraints import (
    ConstraintResult,
    calibrate_constraints,
    mukca_spread_mm,
)
from multical.identify.parameters import ANGLE_SCALE_MM
from multical.io.mukca import import_mukca
from multical.io.realdata import realdata_root
from multical.measurement.constraints import ConstraintSession

REPO = Path(__file__).resolve().parent.parent
PLACEMENTS = ("front", "left", "right-high")
MUKCA_WEIGHT = 1e-4
RIDGES: dict[str, dict[str, Any]] = {
    "plain": {},
    "ridge 30 mm": {"ridge_mm": 30.0},
    "ridge 10 mm": {"ridge_mm": 10.0},
    "ridge 5 mm": {"ridge_mm": 5.0},
    "ridge 3 mm": {"ridge_mm": 3.0},
    "ridge 1 mm": {"ridge_mm": 1.0},
}


def scores(res: ConstraintResult, every: ConstraintSession) -> str:
    out = []
    for name in PLACEMENTS:
        s = every.only([name])
        out.append(mukca_spread_mm(res.predict_base_mm(s.joints_rad), s.socket_index))
    return " | ".join(f"{v:.2f}" for v in out)


def std_mm(res: ConstraintResult) -> dict[str, float]:
    """Each identified error's standard error, mm (angles as arc at 1 m)."""
    angle = ("dtheta", "dalpha", "dbeta")
    return {
        n: float(s) * (ANGLE_SCALE_MM if n.startswith(angle) else 1.0)
        for n, s in zip(res.names, res.std_errors, strict=True)
        if n in res.errors
    }


def well_observed(session: ConstraintSession, threshold_mm: float) -> ConstraintResult:
    """The free fit, then again without its error of largest standard error, until every
    standard error is at most ``threshold_mm``."""
    names: list[str] | str = "all"
    while True:
        res = calibrate_constraints(session, parameters=names)
        s = std_mm(res)
        worst = max(s, key=lambda n: s[n])
        if s[worst] <= threshold_mm:
            return res
        names = [n for n in res.errors if n != worst]


def cv_well_observed(session: ConstraintSession, threshold_mm: float, seeds: range) -> float:
    d = []
    for seed in seeds:
        for test in joint_space_folds(session, 5, seed):
            train = np.setdiff1d(np.arange(session.n_readings), test)
            res = well_observed(session.subset(train), threshold_mm)
            pred = res.predict_base_mm(session.joints_rad[test])
            sock = res.socket_base_mm(session.placements[0], session.socket_index[test])
            d.append(np.linalg.norm(pred - sock, axis=1))
    return float(np.concatenate(d).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--data", type=Path, default=realdata_root(REPO) / "mukca_gen3lite_franzese2025"
    )
    args = ap.parse_args()
    every = import_mukca(args.data, "dinova_2", list(PLACEMENTS))
    front = every.only(["front"])
    free_f, free_a = calibrate_constraints(front), calibrate_constraints(every)
    sf, sa = std_mm(free_f), std_mm(free_a)
    print("1. Standard errors, mm (angles: arc at 1 m), free fit:\n")
    print("| error | front: value | front: std | all three: value | all three: std |")
    print("|---|---|---|---|---|")
    for n in sorted(sf, key=lambda n: -sf[n]):
        k = ANGLE_SCALE_MM if n.startswith(("dtheta", "dalpha", "dbeta")) else 1.0
        print(
            f"| `{n}` | {free_f.errors[n] * k:.2f} | {sf[n]:.2f} | "
            f"{free_a.errors[n] * k:.2f} | {sa[n]:.2f} |"
        )
    ridge = 1.0 / math.sqrt(MUKCA_WEIGHT * front.n_readings)
    print(f"\n2. MUKCa's regulariser on front ({front.n_readings} readings): ridge {ridge:.1f} mm")
    print("\n| trained on front | " + " | ".join(PLACEMENTS) + " |")
    print("|---|" + "---|" * len(PLACEMENTS))
    print(f"| free fit | {scores(free_f, every)} |")
    mukca = calibrate_constraints(front, ridge_mm=ridge)
    print(f"| ridge {ridge:.1f} mm (MUKCa's weight) | {scores(mukca, every)} |")
    print("\n3. Only the well-observed errors (joint-space CV, fold seeds 0-4):\n")
    print("| largest std kept | errors | CV mm | " + " | ".join(PLACEMENTS) + " | dropped |")
    print("|---|---|---|" + "---|" * len(PLACEMENTS) + "---|")
    for t in (math.inf, 3.0, 2.0, 1.5):
        res = free_f if math.isinf(t) else well_observed(front, t)
        cv = cv_well_observed(front, t, range(5))
        dropped = ", ".join(f"`{n}`" for n in free_f.errors if n not in res.errors) or "-"
        label = "any" if math.isinf(t) else f"{t:g} mm"
        print(f"| {label} | {len(res.errors)} | {cv:.3f} | {scores(res, every)} | {dropped} |")
    print("\n4. One joint-space fold draw (mean of 5 seeds in the bench):\n")
    test = {n: scores(calibrate_constraints(front, **st), every) for n, st in RIDGES.items()}
    print("| folds | seed | chosen | " + " | ".join(PLACEMENTS) + " |")
    print("|---|---|---|" + "---|" * len(PLACEMENTS))
    for k in (3, 4, 5, 6, 8):
        for seed in (0, 1, 2):
            fl = joint_space_folds(front, k, seed)
            by = {n: cv_score_mm(front, st, fl) for n, st in RIDGES.items()}
            chosen = min(by, key=lambda n: by[n])
            print(f"| {k} | {seed} | {chosen} | {test[chosen]} |", flush=True)


if __name__ == "__main__":
    main()
