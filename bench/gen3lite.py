"""The Kinova Gen3 lite figures of docs/realdata.md: point constraints over several placements
(``mukca_gen3lite_franzese2025``, robot id dinova_2), scored with MUKCa's metric.

Training sets: ``front`` alone, and ``front`` + ``left`` + ``right-high`` pooled. Each model
is scored on every placement with :func:`~multical.identify.constraints.mukca_spread_mm` (per
socket, the mean distance of the predicted ball centres from their centroid, weighted by
count; no outlier removal). The nominal row uses the URDF with its ball offset.

Settings (the ridge on the errors, Huber or not) are chosen per training set by 5-fold
cross-validation over the training configurations only,
:func:`~multical.identify.constraint_selection.select_setting` with joint-space folds (each
placement's socket's configurations in five k-means clusters in joint space, one held out per
fold; mean over fold seeds 0-4): each fold's model predicts its held-out configurations,
scored by their mean distance from the fold model's fitted socket; the lowest mean wins. The
held-out placements never enter the choice. The table also shows every setting's scores and
the random-fold score (the same, with folds drawn at random), for reading the choice.

Run: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/gen3lite.py [--data DIR]`` (the data from
``$MULTICAL_REALDATA`` or ``../shared/realdata``). Prints the Markdown tables.
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

from multical.identify.constraint_selection import SETTINGS, select_setting
from multical.identify.constraints import (
    ConstraintResult,
    ball_in_base_mm,
    calibrate_constraints,
    mukca_spread_mm,
)
from multical.io.mukca import import_mukca
from multical.io.realdata import realdata_root
from multical.measurement.constraints import ConstraintSession

REPO = Path(__file__).resolve().parent.parent
PLACEMENTS = ("front", "left", "right-high")
TRAININGS = {"front": ["front"], "all three": list(PLACEMENTS)}
PUBLISHED = {
    "nominal": (4.7, 7.5, 4.5),
    "front": (1.5, 2.0, 3.2),
    "all three": (1.75, 1.4, 1.65),
}
FOLDS = 5
SEEDS = (0, 1, 2, 3, 4)


def scores(result: ConstraintResult | None, every: ConstraintSession) -> list[float]:
    out = []
    for name in PLACEMENTS:
        s = every.only([name])
        if result is None:
            pred = ball_in_base_mm(s.robot.mdh, s.tool_frameN_mm, s.joints_rad)
        else:
            pred = result.predict_base_mm(s.joints_rad)
        out.append(mukca_spread_mm(pred, s.socket_index))
    return out


def _commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True
        ).stdout.strip()
    except OSError:
        return "unknown"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--data", type=Path, default=realdata_root(REPO) / "mukca_gen3lite_franzese2025"
    )
    args = ap.parse_args()
    every = import_mukca(args.data, "dinova_2", list(PLACEMENTS))
    head = "| trained on | setting (CV) | " + " | ".join(PLACEMENTS) + " | MUKCa |"
    rows = [head, "|---|---|" + "---|" * len(PLACEMENTS) + "---|"]
    nominal = scores(None, every)
    pub = " / ".join(f"{v:g}" for v in PUBLISHED["nominal"])
    rows.append("| nominal | - | " + " | ".join(f"{v:.2f}" for v in nominal) + f" | {pub} |")
    detail = [
        "| trained on | setting | CV mm, joint-space | CV mm, random | "
        + " | ".join(PLACEMENTS)
        + " |"
    ]
    detail.append("|---|---|---|---|" + "---|" * len(PLACEMENTS))
    for label, train in TRAININGS.items():
        session = every.only(train)
        sel = select_setting(session, SETTINGS, folds="joint-space", n_folds=FOLDS, seeds=SEEDS)
        rand = select_setting(session, SETTINGS, folds="random", n_folds=FOLDS, seeds=SEEDS)
        chosen = sel.chosen
        for name, st in SETTINGS.items():
            sc = scores(calibrate_constraints(session, **st), every)
            mark = " (chosen)" if name == chosen else ""
            mark_r = " (its choice)" if name == rand.chosen else ""
            detail.append(
                f"| {label} | {name}{mark} | {sel.scores_mm[name]:.3f} | "
                f"{rand.scores_mm[name]:.3f}{mark_r} | " + " | ".join(f"{v:.2f}" for v in sc) + " |"
            )
            if name == chosen:
                res = calibrate_constraints(session, **st)
                pub = " / ".join(f"{v:g}" for v in PUBLISHED[label])
                rows.append(
                    f"| {label} | {name} | " + " | ".join(f"{v:.2f}" for v in sc) + f" | {pub} |"
                )
                print(f"{label}: {len(res.errors)} errors identified: {', '.join(res.errors)}")
    print(f"\nMUKCa metric, mm (dinova_2; commit {_commit()}):\n")
    print("\n".join(rows))
    print("\nEvery setting (CV: training configurations only, mean over fold seeds 0-4):\n")
    print("\n".join(detail))


if __name__ == "__main__":
    main()
