"""Evidence and timing for task-space planning and adaptive recalibration. Standalone:

    .venv/bin/python bench/taskspace.py               # the markdown tables (docs/planning.md)
    .venv/bin/python bench/taskspace.py --quick       # fewer robots and rounds (smoke run)
    .venv/bin/python bench/taskspace.py --plot docs/planning-taskspace.png

Run from the repository root. Three parts, each against a baseline in the same run:

1. **Speed** of the selection step: scoring every pool candidate for the next configuration by
   the Woodbury form of ``trace(W M^-1)`` against recomputing the criterion from scratch
   (``trace(W (M + A_j^T A_j)^-1)`` by a solve per candidate); both pick the same row (checked).
2. **Accuracy per cell time** on simulated TX90s (the project's simulator: random true MDH
   errors, the paper's noise: 3 um sensors, 0.0005 deg encoders, 17.2 um mounting, 20 um
   table): today's plan (DETMAX-O1, unweighted identification) at 10-40 configurations
   against the task-space criterion I with the weighted identification, and the adaptive
   recalibration that stops at a target; realised mean TCP error over 100 whole-workspace
   validation configurations against the truth (registered rigidly, no scanner noise), and
   the estimated cell time of each plan (:mod:`multical.planning.timing`).
3. **Prediction against realisation**: the predicted median of one calibration's mean error
   against the realised median over the robots, with the spreads.

``--floor`` runs a fourth part alone: **what a quarter of today's cell time would take**. The
I-optimal plan's predicted mean error at 10-40 configurations when the per-mounting datum
errors (mounting repeatability, the fixture table's error) are smaller than the paper's, the
first count that reaches today's 40-configuration accuracy and its estimated cell time (with
the documented time model, and with one alignment correction per configuration instead of
three), and, for the variants that reach it, the realised mean over the
simulated robots with that noise (the prediction checked).
"""

from __future__ import annotations

import argparse
import datetime as dt
import platform
import shlex
import sys
from typing import Any

import numpy as np
from _harness import console, fmt_ratio, run_rounds

from multical.identify.calibrate import calibrate
from multical.kinematics.mdh import fk_tcp
from multical.planning.collision import Cell
from multical.planning.design import design_rows
from multical.planning.detmax import detmax
from multical.planning.plan import schedule_rows, task_design
from multical.planning.pool import Pool, generate_pool
from multical.planning.taskspace import (
    DeviceNoise,
    TaskDesign,
    _inv,
    _scores,
    predict_accuracy,
    select,
)
from multical.planning.timing import TimeModel
from multical.robots import Rod, staubli_tx90
from multical.simulate.adaptive import run_adaptive, subset
from multical.simulate.session import (
    PAPER_FIXTURE_W_MM,
    SimulationNoise,
    default_T_base_W,
    random_errors,
    simulate_session,
    workspace_configurations,
)
from multical.validation import registered_errors

ROBOT, ROD = staubli_tx90(), Rod(125.0, 500.0, 90.0)
MDH = ROD.tcp_mdh(ROBOT.mdh)
COUNTS = (10, 12, 15, 20, 25, 30, 40)


def naive_scores(d: TaskDesign, M: np.ndarray) -> np.ndarray:
    """phi after adding each candidate, recomputed from M + A_j^T A_j (the baseline)."""
    out = np.empty(len(d.A))
    for j, g in enumerate(d.A):
        out[j] = np.trace(d.W @ np.linalg.inv(M + g.T @ g))
    return out


def speed(d: TaskDesign, rounds: int, progress: bool) -> dict[str, Any]:
    start = select(d, 20, polish=False).index
    M = d.information(start)
    Minv = _inv(M)
    fast = _scores(d, Minv, d.A, +1.0)
    fast[start] = np.inf
    slow = naive_scores(d, M)
    slow[start] = np.inf
    same = int(np.argmin(fast)) == int(np.argmin(slow))
    r = run_rounds(
        {
            "woodbury": lambda _: _scores(d, Minv, d.A, +1.0),
            "recompute": lambda _: naive_scores(d, M),
        },
        [None],
        rounds,
        label=f"score {len(d.A)} candidates",
        progress=progress,
    )
    return {
        "pool": len(d.A),
        "same": same,
        "ms": {k: r.median_ms(k) for k in ("woodbury", "recompute")},
        "ratio": r.ratio("recompute", "woodbury"),
    }


def realised(
    pool: Pool, rows: np.ndarray, robots: int, weighted: bool, noise: DeviceNoise
) -> np.ndarray:
    """Mean registered TCP error (mm) of each simulated robot calibrated from these rows."""
    out = []
    for r in range(robots):
        sess, truth = _robot_session(pool, r)
        res = calibrate(subset(sess, rows), noise=noise.noise_model() if weighted else None)
        out.append(_validation_mean(res.tcp_mdh, truth.tcp_mdh, r))
    return np.asarray(out)


_SESSIONS: dict[int, Any] = {}


def _robot_session(pool: Pool, r: int) -> Any:
    """Robot r's true errors and one reading of every pool row (cached per robot)."""
    if r not in _SESSIONS:
        rng = np.random.default_rng([r, 21])
        errors = random_errors(ROBOT, ROD, rng)
        _SESSIONS[r] = simulate_session(
            ROBOT,
            ROD,
            errors=errors,
            fixture_W_mm=PAPER_FIXTURE_W_MM,
            T_base_W=default_T_base_W(),
            noise=SimulationNoise.paper(),
            seed=rng,
            configurations_rad=pool.q_rad,
            position_index=pool.position_index,
        )
    return _SESSIONS[r]


def _validation_mean(tcp_mdh: np.ndarray, true_tcp_mdh: np.ndarray, r: int) -> float:
    q = workspace_configurations(ROBOT, 100, np.random.default_rng([r, 22]), true_tcp_mdh)
    return float(registered_errors(fk_tcp(tcp_mdh, q), fk_tcp(true_tcp_mdh, q)).mean())


def study(robots: int, progress: bool) -> dict[str, Any]:
    c = Cell(default_T_base_W(), PAPER_FIXTURE_W_MM)
    pool = generate_pool(ROBOT, ROD, c)
    noise = DeviceNoise()
    d = task_design(ROBOT, ROD, c, pool, noise=noise)
    G = design_rows(MDH, pool.q_rad, c.T_base_W)
    rows: dict[str, list[dict[str, Any]]] = {"O1": [], "I": []}
    for n in COUNTS:
        o1 = detmax(G, n, restarts=3, polish=True, rng=np.random.default_rng(0)).index
        ii = select(d, n, starts=(o1,)).index
        for name, idx, weighted in (("O1", o1, False), ("I", ii, True)):
            err = realised(pool, idx, robots, weighted, noise)
            pred = predict_accuracy(d, idx)
            sc = schedule_rows(ROBOT, ROD, c, pool, idx)
            rows[name].append(
                {
                    "n": n,
                    "mean_mm": float(err.mean()),
                    "median_mm": float(np.median(err)),
                    "p10_mm": float(np.quantile(err, 0.1)),
                    "p90_mm": float(np.quantile(err, 0.9)),
                    "pred_mean_mm": pred.mean_mm,
                    "pred_median_mm": pred.robot_mean_median_mm,
                    "pred_p10_mm": pred.robot_mean_p10_mm,
                    "pred_p90_mm": pred.robot_mean_p90_mm,
                    "time_min": sc.total_s / 60.0,
                    "positions": len(set(pool.position_index[idx].tolist())),
                }
            )
            if progress:
                console.log(f"{name} n={n}: {err.mean():.4f} mm, {sc.total_s / 60:.1f} min")
    base = next(r for r in rows["O1"] if r["n"] == 40)
    target = base["mean_mm"]
    order = schedule_rows(ROBOT, ROD, c, pool, np.arange(len(pool))[:: max(1, len(pool) // 60)])
    adaptive = []
    for r in range(robots):
        sess, truth = _robot_session(pool, r)
        run = run_adaptive(
            d,
            pool,
            sess,
            target_mean_mm=target,
            budget=60,
            position_order=order.position_order,
            noise=noise,
        )
        idx = np.asarray(run.rows, dtype=np.int64)
        assert run.result is not None
        adaptive.append(
            {
                "n": len(idx),
                "mean_mm": _validation_mean(run.result.tcp_mdh, truth.tcp_mdh, r),
                "time_min": schedule_rows(ROBOT, ROD, c, pool, idx).total_s / 60.0,
                "positions": len(set(run.positions)),
                "reason": run.reason,
            }
        )
    return {"rows": rows, "target_mm": target, "base": base, "adaptive": adaptive}


def first_reaching(rows: list[dict[str, Any]], target: float) -> dict[str, Any] | None:
    return next((r for r in rows if r["mean_mm"] <= target), None)


def report(sp: dict[str, Any], st: dict[str, Any], robots: int, cmd: str) -> str:
    lines = [
        f"Measured {dt.date.today().isoformat()} on {platform.machine()} "
        f"({platform.python_version()}) with `{cmd}`; {robots} simulated TX90s.",
        "",
        "### Selection step: one added configuration",
        "",
        "| pool | Woodbury scoring (ms) | recomputed from scratch (ms) | speed-up | same choice |",
        "|---|---|---|---|---|",
        f"| {sp['pool']} | {sp['ms']['woodbury']:.2f} | {sp['ms']['recompute']:.1f} | "
        f"{fmt_ratio(sp['ratio'])} | {'yes' if sp['same'] else 'NO'} |",
        "",
        "### Realised accuracy and estimated cell time",
        "",
        "Mean registered TCP error over 100 whole-workspace configurations against the truth, "
        "mean (median; 10-90 % over robots), mm; predicted: the task-space prediction of the "
        "same plan (median of one calibration's mean, 10-90 %).",
        "",
        "| n | today: DETMAX-O1, unweighted | time (min) | I-optimal, weighted | predicted | "
        "time (min) | positions used |",
        "|---|---|---|---|---|---|---|",
    ]
    for a, b in zip(st["rows"]["O1"], st["rows"]["I"], strict=True):
        lines.append(
            f"| {a['n']} | {a['mean_mm']:.4f} ({a['median_mm']:.4f}; {a['p10_mm']:.4f}-"
            f"{a['p90_mm']:.4f}) | {a['time_min']:.1f} | {b['mean_mm']:.4f} ({b['median_mm']:.4f};"
            f" {b['p10_mm']:.4f}-{b['p90_mm']:.4f}) | {b['pred_median_mm']:.4f} "
            f"({b['pred_p10_mm']:.4f}-{b['pred_p90_mm']:.4f}) | {b['time_min']:.1f} | "
            f"{b['positions']} |"
        )
    base, target = st["base"], st["target_mm"]
    hit = first_reaching(st["rows"]["I"], target)
    ad = st["adaptive"]
    ad_mean = float(np.mean([r["mean_mm"] for r in ad]))
    ad_n = float(np.mean([r["n"] for r in ad]))
    ad_t = float(np.mean([r["time_min"] for r in ad]))
    lines += [
        "",
        "### Reaching today's 40-configuration accuracy",
        "",
        "| plan | configurations | estimated cell time (min) | share of today's "
        "| realised mean (mm) |",
        "|---|---|---|---|---|",
        f"| today: DETMAX-O1 40, unweighted | 40 | {base['time_min']:.1f} | 100 % | "
        f"{base['mean_mm']:.4f} |",
    ]
    if hit:
        lines.append(
            f"| I-optimal, fixed count (first count reaching it) | {hit['n']} | "
            f"{hit['time_min']:.1f} | {100 * hit['time_min'] / base['time_min']:.0f} % | "
            f"{hit['mean_mm']:.4f} |"
        )
    else:
        lines.append("| I-optimal, fixed count | not reached at 40 | | | |")
    lines.append(
        f"| adaptive (target {target:.4f} mm predicted mean), mean over robots | {ad_n:.1f} | "
        f"{ad_t:.1f} | {100 * ad_t / base['time_min']:.0f} % | {ad_mean:.4f} |"
    )
    ratios = [
        r["mean_mm"] / r["pred_median_mm"] for r in st["rows"]["I"]
    ]  # realised mean / predicted median
    med_ratio = [r["median_mm"] / r["pred_median_mm"] for r in st["rows"]["I"]]
    lines += [
        "",
        "### Prediction against realisation (I-optimal plans)",
        "",
        "| n | predicted median (mm) | realised median (mm) | realised / predicted |",
        "|---|---|---|---|",
    ]
    for r, q in zip(st["rows"]["I"], med_ratio, strict=True):
        lines.append(f"| {r['n']} | {r['pred_median_mm']:.4f} | {r['median_mm']:.4f} | {q:.2f} |")
    lines.append("")
    lines.append(
        f"Median of realised/predicted medians: {np.median(med_ratio):.2f}; "
        f"realised mean / predicted median: {np.median(ratios):.2f}."
    )
    return "\n".join(lines)


def plot(st: dict[str, Any], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for name, label, mark in (
        ("O1", "today: DETMAX-O1, unweighted", "o-"),
        ("I", "I-optimal, weighted", "s-"),
    ):
        rows = st["rows"][name]
        ax.plot(
            [r["time_min"] for r in rows],
            [1000 * r["mean_mm"] for r in rows],
            mark,
            label=label,
        )
        for r in rows:
            ax.annotate(str(r["n"]), (r["time_min"], 1000 * r["mean_mm"]), fontsize=7)
    ad = st["adaptive"]
    ax.plot(
        [r["time_min"] for r in ad],
        [1000 * r["mean_mm"] for r in ad],
        "x",
        color="tab:green",
        label="adaptive, one robot each",
    )
    ax.axhline(1000 * st["target_mm"], color="grey", ls=":", label="today's 40-configuration mean")
    ax.set_xlabel("estimated cell time (min)")
    ax.set_ylabel("realised mean TCP error (um, registered)")
    ax.set_title("Accuracy per cell time, simulated TX90s, the paper's noise")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


FLOOR_VARIANTS = (
    ("the paper's hardware (17.2 um mounting, 20 um table)", 1.0, 1.0),
    ("table error 2 um (datums re-measured), mounting as the paper's", 1.0, 0.1),
    ("mounting and table halved (8.6 um, 10 um)", 0.5, 0.5),
    ("mounting and table a quarter (4.3 um, 5 um)", 0.25, 0.25),
    ("mounting and table a tenth (1.7 um, 2 um)", 0.1, 0.1),
)
FLOOR_COUNTS = (10, 12, 15, 20, 25, 30, 40)


def _variant_noise(sm: float, st: float) -> tuple[DeviceNoise, SimulationNoise]:
    base, sim = DeviceNoise(), SimulationNoise.paper()
    dn = DeviceNoise(base.sensor_mm, base.encoder_rad, base.mounting_mm * sm, base.table_mm * st)
    sn = SimulationNoise(
        sim.sensor_mm, sim.encoder_rad, sim.datum_mm * sm, sim.fixture_table_mm * st
    )
    return dn, sn


def floor(robots: int, target_mm: float, progress: bool) -> dict[str, Any]:
    """Part 4 (module doc)."""
    c = Cell(default_T_base_W(), PAPER_FIXTURE_W_MM)
    pool = generate_pool(ROBOT, ROD, c)
    G = design_rows(MDH, pool.q_rad, c.T_base_W)
    o1_40 = detmax(G, 40, restarts=3, polish=True, rng=np.random.default_rng(0)).index
    today = schedule_rows(ROBOT, ROD, c, pool, o1_40)
    one_correction = TimeModel(alignment_iterations=1)
    out: list[dict[str, Any]] = []
    for label, sm, st in FLOOR_VARIANTS:
        dn, sn = _variant_noise(sm, st)
        d = task_design(ROBOT, ROD, c, pool, noise=dn)
        row: dict[str, Any] = {"label": label, "pred": {}, "hit": None}
        for n in FLOOR_COUNTS:
            o1 = detmax(G, n, restarts=3, polish=True, rng=np.random.default_rng(0)).index
            idx = select(d, n, starts=(o1,)).index
            pred = predict_accuracy(d, idx)
            row["pred"][n] = pred.mean_mm
            if progress:
                console.log(f"{label}: n={n} predicted {pred.mean_mm:.4f} mm")
            if row["hit"] is None and pred.mean_mm <= target_mm:
                sc = schedule_rows(ROBOT, ROD, c, pool, idx)
                fast = schedule_rows(ROBOT, ROD, c, pool, idx, one_correction)
                realised_mm = []
                for r in range(robots):
                    rng = np.random.default_rng([r, 23])
                    sess, truth = simulate_session(
                        ROBOT,
                        ROD,
                        errors=random_errors(ROBOT, ROD, rng),
                        fixture_W_mm=PAPER_FIXTURE_W_MM,
                        T_base_W=c.T_base_W,
                        noise=sn,
                        seed=rng,
                        configurations_rad=pool.q_rad[idx],
                        position_index=pool.position_index[idx],
                    )
                    res = calibrate(sess, noise=dn.noise_model())
                    realised_mm.append(_validation_mean(res.tcp_mdh, truth.tcp_mdh, r))
                row["hit"] = {
                    "n": n,
                    "time_min": sc.total_s / 60.0,
                    "time_one_correction_min": fast.total_s / 60.0,
                    "realised_mean_mm": float(np.mean(realised_mm)),
                    "positions": len(set(pool.position_index[idx].tolist())),
                }
        out.append(row)
    # the shortest identifiable plan: 10 configurations (27 unknowns, 3 equations each)
    d0 = task_design(ROBOT, ROD, c, pool)
    o1 = detmax(G, 10, restarts=3, polish=True, rng=np.random.default_rng(0)).index
    idx10 = select(d0, 10, starts=(o1,)).index
    sc10 = schedule_rows(ROBOT, ROD, c, pool, idx10)
    sc10_fast = schedule_rows(ROBOT, ROD, c, pool, idx10, one_correction)
    return {
        "variants": out,
        "today_min": today.total_s / 60.0,
        "target_mm": target_mm,
        "per_configuration_s": TimeModel().per_configuration_s,
        "per_configuration_one_correction_s": one_correction.per_configuration_s,
        "ten": sc10,
        "ten_fast": sc10_fast,
        "ten_positions": len(set(pool.position_index[idx10].tolist())),
    }


def floor_report(f: dict[str, Any], robots: int, cmd: str) -> str:
    quarter = f["today_min"] / 4
    head = " | ".join(f"n = {n}" for n in FLOOR_COUNTS)
    lines = [
        f"Measured {dt.date.today().isoformat()} with `{cmd}`; realised: {robots} simulated "
        "TX90s with that noise, weighted identification.",
        "",
        f"Today: DETMAX-O1 40 configurations, {f['today_min']:.2f} min estimated; a quarter is "
        f"**{quarter:.2f} min**. Target: today's 40-configuration mean, {f['target_mm']:.4f} mm.",
        "",
        f"| datum errors | predicted mean (mm), I-optimal: {head} | first count reaching the "
        "target | its time (min; share) | with one alignment correction (min; share) | "
        "realised mean there (mm) |",
        "|---|" + "---|" * len(FLOOR_COUNTS) + "---|---|---|---|",
    ]
    for v in f["variants"]:
        preds = " | ".join(f"{v['pred'][n]:.4f}" for n in FLOOR_COUNTS)
        h = v["hit"]
        if h is None:
            tail = "not reached at 40 | | |"
        else:
            tail = (
                f"{h['n']} ({h['positions']} positions) | {h['time_min']:.2f} "
                f"({100 * h['time_min'] / f['today_min']:.0f} %) | "
                f"{h['time_one_correction_min']:.2f} "
                f"({100 * h['time_one_correction_min'] / f['today_min']:.0f} %) | "
                f"{h['realised_mean_mm']:.4f} |"
            )
        lines.append(f"| {v['label']} | {preds} | {tail}")
    t, tf = f["ten"], f["ten_fast"]
    lines += [
        "",
        f"The shortest identifiable plan (10 configurations at {f['ten_positions']} positions, "
        f"I-optimal): {t.total_s / 60:.2f} min = moves {t.moves_s:.0f} s + measuring "
        f"{t.measuring_s:.0f} s ({f['per_configuration_s']:.1f} s a configuration: approach, "
        f"3 alignment corrections, settle, read, retreat) + switching {t.switching_s:.0f} s "
        f"({t.switches} switches); with one alignment correction {tf.total_s / 60:.2f} min "
        f"({f['per_configuration_one_correction_s']:.1f} s a configuration).",
    ]
    return "\n".join(lines)


def floor_plot(f: dict[str, Any], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for v in f["variants"]:
        ax.plot(FLOOR_COUNTS, [1000 * v["pred"][n] for n in FLOOR_COUNTS], "o-", label=v["label"])
    ax.axhline(1000 * f["target_mm"], color="grey", ls=":", label="today's 40-configuration mean")
    ax.axvline(10, color="tab:red", ls="--", lw=0.8)
    ax.annotate(
        f"10 configurations (the minimum):\n{f['ten'].total_s / 60:.2f} min; a quarter of "
        f"today is {f['today_min'] / 4:.2f} min",
        (10.3, 1000 * f["target_mm"] * 1.35),
        fontsize=7,
        color="tab:red",
    )
    ax.set_xlabel("configurations (I-optimal plan)")
    ax.set_ylabel("predicted mean TCP error (um, registered)")
    ax.set_title("The per-mounting datum floor, simulated TX90")
    ax.legend(fontsize=6.5)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="8 robots, 3 rounds")
    ap.add_argument("--robots", type=int, default=24)
    ap.add_argument("--plot", help="write the accuracy-per-time plot here (PNG)")
    ap.add_argument("--floor", action="store_true", help="part 4 alone (module doc)")
    ap.add_argument(
        "--target-mm", type=float, default=0.0223, help="--floor: today's 40-configuration mean"
    )
    args = ap.parse_args()
    robots = 8 if args.quick else args.robots
    if args.floor:
        cmd = "python bench/taskspace.py " + shlex.join(sys.argv[1:])
        f = floor(robots, args.target_mm, progress=True)
        print(floor_report(f, robots, cmd))
        if args.plot:
            floor_plot(f, args.plot)
        return 0
    rounds = 3 if args.quick else 9
    cmd = "python bench/taskspace.py " + shlex.join(sys.argv[1:])
    c = Cell(default_T_base_W(), PAPER_FIXTURE_W_MM)
    pool = generate_pool(ROBOT, ROD, c)
    d = task_design(ROBOT, ROD, c, pool)
    sp = speed(d, rounds, progress=True)
    st = study(robots, progress=True)
    print(report(sp, st, robots, cmd.strip()))
    if args.plot:
        plot(st, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
