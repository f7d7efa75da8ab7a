"""The real-data figures of docs/realdata.md: calibrations from measured tracker points,
scored on held-out measured poses.

- UR5 (``pauljac_ur5_jacobi2025``): calibrated on the 1,000 grid poses, scored on the 20
  random poses in the instrument frame with the identified frame (no re-registration): mean
  with its 95 % interval (Student t), max.
- UR10 (``ipa_ur10_landgraf2021``, series C): a seeded split of the 2,773 random poses into
  1,000 held-out test poses and a calibration pool; calibrated from the pool's first 30 / 60 /
  300 poses, scored on the 1,000 test poses in the tracker frame (no re-registration); the
  first split in full, then the test mean of every split (seeds 0-4 by default).

Settings (unweighted, sigma-weighted, Huber) are chosen per calibration set by 5-fold
cross-validation within the calibration poses (the lowest mean held-out-fold error); the test
poses are used for the score only. For the UR10 the same cross-validation chooses among the
models too (``MODELS``: the probe's position alone or its pose; geometric, or with joint
compliance from preset masses or lumped coefficients): "geometric" is the best geometric
candidate, "best" the best of all. The nominal row fits only the instrument frame and the
target (no robot errors).

Run: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/realdata.py [--data DIR] [--seeds 0 1 2 3 4]``
(the data from ``$MULTICAL_REALDATA`` or ``../shared/realdata``). Prints the Markdown table.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from multical.identify.compliance import joint_harmonics, tracker_compliance
from multical.identify.tracker import TrackerResult, calibrate_tracker, target_in_base_mm
from multical.io.realdata import (
    ipa_ur10_landgraf2021,
    pauljac_ur5_jacobi2025,
    realdata_root,
)
from multical.measurement.tracker import TrackerSession

REPO = Path(__file__).resolve().parent.parent
SETTINGS: dict[str, dict[str, Any]] = {
    "unweighted": {},
    "sigma-weighted": {"weighted": True},
    "huber": {"robust": "huber"},
}
T975 = {19: 2.093}


def _errors(result: TrackerResult, session: TrackerSession) -> np.ndarray:
    pred = result.predict_I_mm(session.joints_rad)
    return np.asarray(np.linalg.norm(pred - session.points_I_mm, axis=1))


def _interval(d: np.ndarray) -> tuple[float, float]:
    from scipy.stats import t

    half = float(t.ppf(0.975, len(d) - 1)) * float(d.std(ddof=1)) / np.sqrt(len(d))
    return float(d.mean() - half), float(d.mean() + half)


def _choose(session: TrackerSession, folds: int, seed: int) -> tuple[str, dict[str, float]]:
    """The setting with the lowest k-fold cross-validated mean error on ``session`` alone."""
    names = [n for n in SETTINGS if n != "sigma-weighted" or session.sigma_I_mm is not None]
    order = np.random.default_rng(seed).permutation(session.n_readings)
    parts = np.array_split(order, folds)
    cv: dict[str, float] = {}
    for name in names:
        errs = []
        for i in range(folds):
            train = np.concatenate([parts[j] for j in range(folds) if j != i])
            res = calibrate_tracker(session.subset(train), **SETTINGS[name])
            errs.append(_errors(res, session.subset(parts[i])))
        cv[name] = float(np.concatenate(errs).mean())
    return min(cv, key=lambda n: cv[n]), cv


def _row(label: str, res: TrackerResult, test: TrackerSession, extra: str) -> str:
    d = _errors(res, test)
    lo, hi = _interval(d)
    return (
        f"| {label} | {res.rank} | {d.mean():.3f} [{lo:.3f}, {hi:.3f}] | "
        f"{np.percentile(d, 95):.3f} | {d.max():.3f} | {extra} |"
    )


def ur5(root: Path) -> list[str]:
    folder = root / "pauljac_ur5_jacobi2025"
    grid = pauljac_ur5_jacobi2025(folder, "grid")
    test = pauljac_ur5_jacobi2025(folder, "random")
    before = np.linalg.norm(test.points_I_mm - _planned(test), axis=1)
    lo, hi = _interval(before)
    rows = [
        "| UR5 model | unknowns | mean mm [95 % interval] | p95 mm | max mm | settings |",
        "|---|---|---|---|---|---|",
        f"| nominal, the source's registration (its `dif`) | - | {before.mean():.3f} "
        f"[{lo:.3f}, {hi:.3f}] | {np.percentile(before, 95):.3f} | {before.max():.3f} | - |",
    ]
    nominal = calibrate_tracker(grid, parameters=[])
    rows.append(_row("nominal, frame and target fitted on the grid", nominal, test, "-"))
    choice, cv = _choose(grid, 5, 0)
    res = calibrate_tracker(grid, **SETTINGS[choice])
    rows.append(_row("calibrated on the 1,000 grid poses", res, test, _cv_text(choice, cv)))
    return rows


def _planned(session: TrackerSession) -> np.ndarray:
    """The source's targets: the nominal FK of the planned SMR offset (the dataset README's
    check: (0, 0.07, 31) mm in the flange), identity frame."""
    target = session.target_frameN_mm + np.array([0.0, 0.07, 0.0])
    return target_in_base_mm(session.robot.mdh, target, session.joints_rad)


def _cv_text(choice: str, cv: dict[str, float]) -> str:
    parts = ", ".join(f"{n} {v:.3f}" for n, v in cv.items())
    return f"{choice} (5-fold CV mean mm: {parts})"


MODELS: dict[str, tuple[bool, str | None, int, float | None]] = {
    "points, geometric": (False, None, 0, None),
    "poses, geometric": (True, None, 0, None),
    "poses, compliant (preset)": (True, "preset", 0, None),
    "poses, compliant (lumped)": (True, "lumped", 0, None),
    "poses, harmonics 1-20 (prior 0.1 mrad)": (True, None, 20, 1e-4),
    "poses, harmonics 1-30 (prior 0.1 mrad)": (True, None, 30, 1e-4),
    "poses, harmonics 1-30 (prior 0.3 mrad)": (True, None, 30, 3e-4),
    "poses, harmonics 1-40 (prior 0.1 mrad)": (True, None, 40, 1e-4),
    "poses, harmonics 1-50 (prior 0.1 mrad)": (True, None, 50, 1e-4),
}
"""The UR10 candidates: whether the probe's orientation is used, the compliance, and the
periodic joint errors: harmonics 1..K cycles per revolution of every joint's own angle (0: none)
with a zero-mean prior of that standard deviation on each coefficient (rad). The harmonic
candidates are cross-validated unweighted only (HARMONIC_SETTINGS: the fits are the slow
ones)."""
HARMONIC_SETTINGS = ("unweighted",)


def _settings(model: str) -> tuple[str, ...]:
    return tuple(SETTINGS) if MODELS[model][2] == 0 else HARMONIC_SETTINGS


def _points_only(session: TrackerSession) -> TrackerSession:
    return TrackerSession(
        session.robot,
        session.joints_rad,
        session.points_I_mm,
        session.sigma_I_mm,
        session.target_frameN_mm,
        session.instrument,
    )


def _fit(session: TrackerSession, model: str, setting: str) -> TrackerResult:
    poses, comp, K, prior = MODELS[model]
    s = session if poses else _points_only(session)
    compliance = None if comp is None else tracker_compliance(session.robot.model, comp)
    if K:
        joints = tuple(range(1, session.robot.n_joints + 1))
        compliance = joint_harmonics(
            session.robot.model, joints, tuple(range(1, K + 1)), prior, compliance
        )
    return calibrate_tracker(s, compliance=compliance, **SETTINGS[setting])


def _cv_models(session: TrackerSession, folds: int, seed: int) -> dict[tuple[str, str], float]:
    """The k-fold cross-validated mean position error (mm) of every model and setting, on the
    calibration poses alone (the same folds for all)."""
    order = np.random.default_rng(seed).permutation(session.n_readings)
    parts = np.array_split(order, folds)
    cv: dict[tuple[str, str], float] = {}
    for model in MODELS:
        for setting in _settings(model):
            errs = []
            for i in range(folds):
                train = np.concatenate([parts[j] for j in range(folds) if j != i])
                res = _fit(session.subset(train), model, setting)
                errs.append(_errors(res, session.subset(parts[i])))
            cv[model, setting] = float(np.concatenate(errs).mean())
    return cv


def ur10(root: Path, seed: int) -> tuple[list[str], dict[int, tuple[float, float]], Any]:
    """The table of one split, the test mean (mm) of the CV-chosen geometric and best model of
    each calibration size, and the best 300-pose result with every candidate's CV mean."""
    c = ipa_ur10_landgraf2021(root / "ipa_ur10_landgraf2021", "C")
    order = np.random.default_rng(seed).permutation(c.n_readings)
    test, pool = c.subset(order[:1000]), order[1000:]
    rows = [
        "| UR10, series C | model (CV-chosen) | unknowns | mean mm [95 % interval] | p95 mm "
        "| max mm | 5-fold CV mean mm |",
        "|---|---|---|---|---|---|---|",
    ]
    means: dict[int, tuple[float, float]] = {}
    best300: tuple[TrackerResult, dict[tuple[str, str], float]] | None = None
    for n in (30, 60, 300):
        cal = c.subset(pool[:n])
        if n == 60:
            nominal = calibrate_tracker(_points_only(cal), parameters=[])
            d = _errors(nominal, test)
            lo, hi = _interval(d)
            rows.append(
                f"| nominal, frame and target fitted on 60 | - | {nominal.rank} | {d.mean():.3f} "
                f"[{lo:.3f}, {hi:.3f}] | {np.percentile(d, 95):.3f} | {d.max():.3f} | - |"
            )
        cv = _cv_models(cal, 5, seed)
        geo = min(
            (k for k in cv if MODELS[k[0]][1] is None and MODELS[k[0]][2] == 0),
            key=lambda k: cv[k],
        )
        best = min(cv, key=lambda k: cv[k])
        out = []
        for label, key in (("geometric", geo), ("best", best)):
            res = _fit(cal, *key)
            d = _errors(res, test)
            lo, hi = _interval(d)
            rows.append(
                f"| {n} poses, {label} | {key[0]}, {key[1]} | {res.rank} | {d.mean():.3f} "
                f"[{lo:.3f}, {hi:.3f}] | {np.percentile(d, 95):.3f} | {d.max():.3f} "
                f"| {cv[key]:.3f} |"
            )
            out.append(float(d.mean()))
            if n == 300 and label == "best":
                best300 = (res, cv)
        means[n] = (out[0], out[1])
    return rows, means, best300


def _cv_table(cv: dict[tuple[str, str], float]) -> list[str]:
    """Every candidate's 5-fold CV mean (mm)."""
    head = "| model | " + " | ".join(SETTINGS) + " |"
    rows = [head, "|---" * (len(SETTINGS) + 1) + "|"]
    for model in MODELS:
        cells = [f"{cv[model, s]:.3f}" if (model, s) in cv else "-" for s in SETTINGS]
        rows.append(f"| {model} | " + " | ".join(cells) + " |")
    return rows


def _identifiable(res: TrackerResult) -> list[str]:
    held = ", ".join(f"`{n}` ({why})" for n, why in res.left_out.items())
    names = [n for n in res.identified if not n.startswith("h")]
    harm = res.compliance.harmonics if res.compliance is not None else ()
    text = ", ".join(f"`{n}`" for n in names)
    if harm:
        joints = sorted({j for j, _ in harm})
        ks = sorted({k for _, k in harm})
        text += (
            f"; the harmonics `h{{j}}_s{{k}}`, `h{{j}}_c{{k}}` of joints {joints[0]}-{joints[-1]}, "
            f"k = {ks[0]}-{ks[-1]} ({2 * len(harm)}, under the prior)"
        )
    return [
        f"Identified ({res.rank} unknowns): " + text + ".",
        "",
        f"Held at nominal: {held}.",
    ]


def other_series(root: Path, seed: int, res: TrackerResult) -> list[str]:
    """A 300-pose calibration ``res`` of split ``seed`` scored on series A, B and D after a best
    rigid fit of its predictions onto each series (other days, other tracker set-ups)."""
    from multical.kinematics.transforms import kabsch

    folder = root / "ipa_ur10_landgraf2021"
    c = ipa_ur10_landgraf2021(folder, "C")
    order = np.random.default_rng(seed).permutation(c.n_readings)
    cal = c.subset(order[1000:][:300])
    nominal = calibrate_tracker(_points_only(cal), parameters=[])
    rows = [
        "| series (rigid re-registration) | poses | nominal mean / max mm "
        "| calibrated mean [95 % interval] | p95 mm | max mm |",
        "|---|---|---|---|---|---|",
    ]
    for series in ("A", "B", "D"):
        other = ipa_ur10_landgraf2021(folder, series)
        out = []
        for model in (nominal, res):
            pred = model.predict_I_mm(other.joints_rad)
            T = kabsch(pred, other.points_I_mm)
            d = np.linalg.norm(pred @ T[:3, :3].T + T[:3, 3] - other.points_I_mm, axis=1)
            out.append(d)
        lo, hi = _interval(out[1])
        rows.append(
            f"| {series} | {other.n_readings} | {out[0].mean():.3f} / {out[0].max():.3f} | "
            f"{out[1].mean():.3f} [{lo:.3f}, {hi:.3f}] | {np.percentile(out[1], 95):.3f} | "
            f"{out[1].max():.3f} |"
        )
    return rows


def floor(root: Path, seed: int) -> list[str]:
    """Where the UR10's floor is (split ``seed``): the best model class on the whole pool
    (1,773 poses), what a temperature term and a nearest-neighbour correction of the residual
    would give, all scored on the 1,000 test poses."""
    from scipy.spatial import cKDTree

    c = ipa_ur10_landgraf2021(root / "ipa_ur10_landgraf2021", "C")
    order = np.random.default_rng(seed).permutation(c.n_readings)
    test, pool = c.subset(order[:1000]), c.subset(order[1000:])
    rows = ["| model on the 1,773 pool poses | test mean mm | training rms mm |", "|---|---|---|"]
    res = _fit(pool, "poses, compliant (lumped)", "unweighted")
    floor_models = (
        "poses, geometric",
        "poses, compliant (lumped)",
        "poses, harmonics 1-30 (prior 0.1 mrad)",
        "poses, harmonics 1-50 (prior 0.1 mrad)",
    )
    for model in floor_models:
        r = _fit(pool, model, "unweighted")
        rows.append(
            f"| {model} | {_errors(r, test).mean():.3f} | {r.residual_stats()['rms_mm']:.3f} |"
        )
    # temperature: a uniform expansion of the arm about the base by k per K (one unknown),
    # fitted to the lumped model's pool residual
    assert pool.temperature_C is not None and test.temperature_C is not None
    T_I_base = np.linalg.inv(res.T_base_I)
    t0 = float(pool.temperature_C.mean())
    lever = res.predict_I_mm(pool.joints_rad) - T_I_base[:3, 3]
    col = ((pool.temperature_C - t0)[:, None] * lever).ravel()
    k = -float(col @ res.residual_I_mm.ravel()) / float(col @ col)
    lever_t = res.predict_I_mm(test.joints_rad) - T_I_base[:3, 3]
    pred_t = res.predict_I_mm(test.joints_rad) + k * (test.temperature_C - t0)[:, None] * lever_t
    d_t = np.linalg.norm(pred_t - test.points_I_mm, axis=1).mean()
    span = float(pool.temperature_C.max() - pool.temperature_C.min())
    rows.append(
        f"| lumped + uniform thermal expansion ({k:.2e} per K fitted; the pool spans {span:.2f} K) "
        f"| {d_t:.3f} | - |"
    )
    # the residual's own smoothness: correct each test pose by the mean pool residual of its
    # nearest pool poses in joint space, after the lumped model and after the harmonics
    tree = cKDTree(pool.joints_rad)
    harm = _fit(pool, floor_models[-1], "unweighted")
    for label, r in (("lumped", res), ("harmonics 1-50", harm)):
        rows.extend(_knn_rows(label, r, pool, test, tree))
    return rows


def _knn_rows(
    label: str, res: TrackerResult, pool: TrackerSession, test: TrackerSession, tree: Any
) -> list[str]:
    rows = []
    base = res.predict_I_mm(test.joints_rad) - test.points_I_mm
    for kk in (1, 10):
        dist, idx = tree.query(test.joints_rad, k=kk)
        idx = idx.reshape(len(base), -1)
        corr = res.residual_I_mm[idx].mean(axis=1)
        d = np.linalg.norm(base - corr, axis=1).mean()
        near = float(np.median(np.asarray(dist).reshape(len(base), -1)[:, 0]))
        rows.append(
            f"| {label} + the mean residual of the {kk} nearest pool poses in joint space "
            f"(median nearest {near:.3f} rad) | {d:.3f} | - |"
        )
    return rows


def _summary(per_seed: dict[int, dict[int, tuple[float, float]]]) -> list[str]:
    seeds = sorted(per_seed)
    head = "| poses | model | " + " | ".join(f"split {s}" for s in seeds) + " | mean of splits |"
    rows = [head, "|---" * (len(seeds) + 3) + "|"]
    for n in (30, 60, 300):
        for i, label in enumerate(("geometric", "best")):
            vals = [per_seed[s][n][i] for s in seeds]
            cells = " | ".join(f"{v:.3f}" for v in vals)
            rows.append(f"| {n} | {label} | {cells} | {np.mean(vals):.3f} |")
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--data", help="folder holding the data sets (default: see module doc)")
    p.add_argument(
        "--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="the UR10 splits' seeds"
    )
    p.add_argument("--floor-only", action="store_true", help="print only the UR10 floor table")
    args = p.parse_args(argv)
    root = Path(args.data) if args.data else realdata_root(REPO)
    if not (root / "pauljac_ur5_jacobi2025").is_dir():
        print(f"no data sets at {root}: set --data or $MULTICAL_REALDATA", file=sys.stderr)
        return 2
    commit = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
        capture_output=True,
        text=True,
        check=False,
    ).stdout.strip()
    if args.floor_only:
        print("\n".join(floor(root, args.seeds[0])))
        return 0
    seeds = " ".join(str(v) for v in args.seeds)
    print(f"Generated by `bench/realdata.py --seeds {seeds}` at commit {commit}.\n")
    print("\n".join(ur5(root)))
    print()
    per_seed: dict[int, dict[int, tuple[float, float]]] = {}
    best300 = None
    for seed in args.seeds:
        rows, per_seed[seed], res = ur10(root, seed)
        if seed == args.seeds[0]:
            best300 = res
            print(f"UR10 split {seed}:\n")
            print("\n".join(rows))
    assert best300 is not None
    s0 = args.seeds[0]
    print(f"\nUR10, every candidate's 5-fold CV mean mm on the 300 poses of split {s0}:\n")
    print("\n".join(_cv_table(best300[1])))
    print(f"\nUR10, the best 300-pose model of split {s0}:\n")
    print("\n".join(_identifiable(best300[0])))
    print("\nUR10 test mean (mm), CV-chosen geometric and best model, per split:\n")
    print("\n".join(_summary(per_seed)))
    print(f"\nUR10, the floor (split {s0}, scored on its 1,000 test poses):\n")
    print("\n".join(floor(root, s0)))
    print(f"\nUR10, the best model on 300 C poses (split {s0}), other series:\n")
    print("\n".join(other_series(root, s0, best300[0])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
