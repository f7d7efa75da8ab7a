"""Benchmark and evidence for measurement planning. Standalone:

    .venv/bin/python bench/plan.py            # prints the markdown tables
    .venv/bin/python bench/plan.py --quick    # fewer rounds and seeds (smoke run)

Run from the repository root. Four parts, each against a baseline in the same run:

1. **Speed**: DETMAX picking 40 of a 5 x 1000 pool (finer orientation grid, 1000 configurations
   sampled per mounting position), the determinant-lemma exchange against a naive exchange
   that recomputes every candidate's determinant (``slogdet``); both start from the same
   greedy set and make the same choices (checked). Also the full default DETMAX (greedy start
   + excursions up to size 3), one start. Interleaved rounds, medians (bench/_harness.py).
2. **Quality**: O1 of DETMAX (the plan's default: 5 starts) against the best and the median of
   20 single random-start DETMAX runs, greedy, and random selection (20 draws), n = 20/30/40,
   on the default TX90 pool.
3. **Validation**: simulated TX90s (the core's simulator: random true errors, 3 um sensor
   noise), calibrated from n = 30 configurations chosen by DETMAX or at random from the same
   pool; mean position error on 100 whole-workspace validation configurations; per seed.
4. **Cell time**: the estimated time of 40-configuration plans in pool order against the
   optimised order, against the paper's 30.5 min.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from _harness import console, fmt_ratio, run_rounds

from multical.identify.calibrate import calibrate
from multical.kinematics.mdh import fk_tcp
from multical.planning.collision import Cell, joint_move_free
from multical.planning.design import design_rows
from multical.planning.detmax import detmax, greedy, naive_exchange, random_selection
from multical.planning.plan import blocked_moves, make_plan
from multical.planning.pool import generate_pool
from multical.planning.timing import PAPER_MINUTES_40, schedule
from multical.robots import Rod, staubli_tx90
from multical.simulate.session import (
    PAPER_FIXTURE_W_MM,
    SimulationNoise,
    default_T_base_W,
    random_errors,
    simulate_session,
    simulate_validation,
)
from multical.validation import accuracy

ROOT = Path(__file__).resolve().parent.parent
ROBOT, ROD = staubli_tx90(), Rod(125.0, 500.0, 90.0)
MDH = ROD.tcp_mdh(ROBOT.mdh)


def cell() -> Cell:
    return Cell(default_T_base_W(), PAPER_FIXTURE_W_MM)


def big_pool_rows(per_position: int = 1000, seed: int = 0) -> np.ndarray:
    c = cell()
    pool = generate_pool(ROBOT, ROD, c, latitude_step_deg=7.5, roll_step_deg=15.0)
    rng = np.random.default_rng(seed)
    idx = np.concatenate(
        [
            rng.choice(np.flatnonzero(pool.position_index == j), per_position, replace=False)
            for j in range(5)
        ]
    )
    return design_rows(MDH, pool.q_rad[idx], c.T_base_W)


def speed(rounds: int, progress: bool) -> dict[str, Any]:
    G = big_pool_rows()
    start = random_selection(G, 40, np.random.default_rng(7)).index  # many exchanges to make
    fast = detmax(G, 40, start=start, max_excursion=1)
    slow = naive_exchange(G, start)
    same = bool(np.array_equal(fast.index, slow.index))
    contenders = {
        "lemma": lambda _: detmax(G, 40, start=start, max_excursion=1),
        "naive": lambda _: naive_exchange(G, start),
        "default": lambda _: detmax(G, 40),
        "polished": lambda _: detmax(G, 40, polish=True),
    }
    r = run_rounds(contenders, [None], rounds, label="DETMAX 40 of 5 x 1000", progress=progress)
    lemma_O1 = fast.observability.O1
    return {
        "pool": len(G),
        "same": same,
        "exchanges": fast.exchanges,
        "ms": {k: r.median_ms(k) for k in contenders},
        "ratio": r.ratio("naive", "lemma"),
        "default_O1": detmax(G, 40).observability.O1,
        "polished_O1": detmax(G, 40, polish=True).observability.O1,
        "lemma_O1": lemma_O1,
        "start_O1": random_selection(G, 40, np.random.default_rng(7)).observability.O1,
    }


def quality(pool_rows: np.ndarray, restarts: int = 20) -> list[dict[str, float]]:
    out = []
    for n in (20, 30, 40):
        default = detmax(
            pool_rows, n, restarts=3, polish=True, rng=np.random.default_rng(0)
        ).observability.O1
        single = detmax(pool_rows, n).observability.O1
        runs = [
            detmax(
                pool_rows, n, start="random", rng=np.random.default_rng(100 + k)
            ).observability.O1
            for k in range(restarts)
        ]
        rand = [
            random_selection(pool_rows, n, np.random.default_rng(k)).observability.O1
            for k in range(restarts)
        ]
        out.append(
            {
                "n": n,
                "default": default,
                "single": single,
                "best_random_start": max(runs),
                "median_random_start": float(np.median(runs)),
                "greedy": greedy(pool_rows, n).observability.O1,
                "random_median": float(np.median(rand)),
                "random_max": max(rand),
            }
        )
    return out


NOISE = SimulationNoise.paper()
"""The paper's hardware: 3 um sensors, 17.2 um mean mounting error, 20 um CMM table, encoders."""


def validation(seeds: int, n: int = 30) -> list[dict[str, float]]:
    c = cell()
    pool = generate_pool(ROBOT, ROD, c)
    G = design_rows(MDH, pool.q_rad, c.T_base_W)
    plan_idx = detmax(G, n, restarts=3, polish=True).index
    rows = []
    for s in range(seeds):
        rng = np.random.default_rng(1000 + s)
        e = random_errors(ROBOT, ROD, rng)
        res = {}
        rand_idx = random_selection(G, n, np.random.default_rng(s)).index
        for name, idx in (("detmax", plan_idx), ("random", rand_idx)):
            session, truth = simulate_session(
                ROBOT,
                ROD,
                errors=e,
                T_base_W=c.T_base_W,
                configurations_rad=pool.q_rad[idx],
                position_index=pool.position_index[idx],
                noise=NOISE,
                seed=2000 + s,
            )
            result = calibrate(session)
            qv, pv = simulate_validation(truth, ROBOT, 100, seed=3000 + s)
            res[name] = accuracy(fk_tcp(result.tcp_mdh, qv), pv).mean_mm
            qt, pt = simulate_validation(truth, ROBOT, 100, noise_mm=0.0, seed=3000 + s)
            res[f"{name}_true"] = accuracy(fk_tcp(result.tcp_mdh, qt), pt).mean_mm
            res[f"{name}_O1"] = result.observability.O1
        nominal_q, nominal_p = simulate_validation(truth, ROBOT, 100, seed=3000 + s)
        res["nominal"] = accuracy(fk_tcp(MDH, nominal_q), nominal_p).mean_mm
        res["seed"] = s
        rows.append(res)
    return rows


def cell_time(seeds: int) -> list[dict[str, float]]:
    c = cell()
    pool = generate_pool(ROBOT, ROD, c)
    rows = []
    for s in range(seeds):
        plan = make_plan(ROBOT, ROD, c, 40, seed=s, pool=pool)
        idx = plan.selection.index  # pool order (sorted pool rows)
        qa, pos = pool.q_retreat_rad[idx], pool.position_index[idx]
        blocked = blocked_moves(ROBOT, ROD, c, qa, pos)
        home_free = joint_move_free(MDH, ROD, qa, np.zeros_like(qa), pos, c)
        base = schedule(qa, pos, optimise=False, blocked=blocked, home_free=home_free)
        best = plan.schedule
        rows.append(
            {
                "seed": s,
                "pool_order_s": base.total_s,
                "pool_order_moves_s": base.moves_s,
                "ordered_s": best.total_s,
                "ordered_moves_s": best.moves_s,
                "measuring_s": best.measuring_s,
                "switching_s": best.switching_s,
                "blocked_pool_order": base.blocked_moves,
                "blocked_ordered": best.blocked_moves,
                "via_pool_order": base.via_home_moves,
                "via_ordered": best.via_home_moves,
            }
        )
    return rows


def tables(sp: dict[str, Any], q: list[dict[str, float]], v: list[dict[str, float]],
           t: list[dict[str, float]]) -> str:  # fmt: skip
    ms = sp["ms"]
    lines = [
        "### Speed: DETMAX picking 40 of a 5 x 1000 pool",
        "",
        "| contender | median ms | vs naive |",
        "| --- | ---: | ---: |",
        f"| naive exchange (slogdet of every candidate) | {ms['naive']:.1f} | 1.0x |",
        f"| DETMAX, determinant lemma + Woodbury (same start, size-1 excursions) | "
        f"{ms['lemma']:.1f} | **{fmt_ratio(sp['ratio'])}** |",
        f"| DETMAX default (greedy start + excursions up to 3), one start | "
        f"{ms['default']:.1f} | (target < 500 ms) |",
        f"| DETMAX default + Fedorov pair-exchange polish, one start | {ms['polished']:.1f} | |",
        "",
        f"Pool {sp['pool']} configurations. The first two rows start from the same random set "
        f"(O1 {sp['start_O1']:.4f}) and make the same {sp['exchanges']} exchanges to O1 "
        f"{sp['lemma_O1']:.4f} (same choices: {'yes' if sp['same'] else '**NO**'}); the "
        f"default reaches {sp['default_O1']:.4f}, polished {sp['polished_O1']:.4f}.",
        "",
        "### Quality: O1 against 20 random-restart runs and random selection",
        "",
        "| n | plan default (DETMAX, 3 starts + Fedorov polish) | DETMAX, 1 start (greedy) "
        "| best of 20 "
        "random-start runs | median of them | default vs best | greedy | random selection, "
        "median of 20 (max) | DETMAX vs random |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in q:
        gap = 100 * (r["default"] / r["best_random_start"] - 1)
        lines.append(
            f"| {r['n']} | {r['default']:.4f} | {r['single']:.4f} | {r['best_random_start']:.4f} | "
            f"{r['median_random_start']:.4f} | {gap:+.2f} % | {r['greedy']:.4f} | "
            f"{r['random_median']:.4f} ({r['random_max']:.4f}) | "
            f"+{100 * (r['default'] / r['random_median'] - 1):.1f} % |"
        )
    det = np.array([r["detmax"] for r in v])
    ran = np.array([r["random"] for r in v])
    nom = np.array([r["nominal"] for r in v])
    det_t = np.array([r["detmax_true"] for r in v])
    ran_t = np.array([r["random_true"] for r in v])
    lines += [
        "",
        f"### Validation: simulated TX90s, 30 configurations, {len(v)} seeds",
        "",
        "Noise: `SimulationNoise.paper()` (sensors 3 um, mounting 17.2 um mean, CMM table "
        "20 um, encoders 0.0005 deg); validation "
        "by the paper's laser scanner (43 um noise, 100 whole-workspace configurations, rigid "
        "registration), and against the noise-free truth (the identification error alone).",
        "",
        "| | nominal | DETMAX plan | random plan (same pool) |",
        "| --- | ---: | ---: | ---: |",
        f"| mean error, median over seeds (mm) | {np.median(nom):.4f} | **{np.median(det):.4f}** | "
        f"{np.median(ran):.4f} |",
        f"| mean error, mean over seeds (mm) | {nom.mean():.4f} | {det.mean():.4f} | "
        f"{ran.mean():.4f} |",
        f"| seeds where the plan is better | | {int((det < ran).sum())} of {len(v)} | |",
        f"| identification error alone: mean error against the noise-free truth, median over "
        f"seeds (mm) | | **{np.median(det_t):.4f}** | {np.median(ran_t):.4f} |",
        f"| same, mean over seeds (mm) | | {det_t.mean():.4f} | {ran_t.mean():.4f} |",
        f"| seeds where the plan is better (noise-free truth) | | "
        f"{int((det_t < ran_t).sum())} of {len(v)} | |",
        f"| O1 (median) | | {np.median([r['detmax_O1'] for r in v]):.4f} | "
        f"{np.median([r['random_O1'] for r in v]):.4f} |",
        "",
        "### Cell time: 40-configuration plans, pool order vs optimised order",
        "",
        "| plan seed | pool order (min) | ordered (min) | cut | moves pool order / ordered (s) "
        "| measuring (s) | switching (s) | via home (pool / ordered) | still blocked |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in t:
        cut = 100 * (1 - r["ordered_s"] / r["pool_order_s"])
        lines.append(
            f"| {r['seed']} | {r['pool_order_s'] / 60:.2f} | {r['ordered_s'] / 60:.2f} | "
            f"{cut:.1f} % | {r['pool_order_moves_s']:.0f} / {r['ordered_moves_s']:.0f} | "
            f"{r['measuring_s']:.0f} | {r['switching_s']:.0f} | "
            f"{r['via_pool_order']} / {r['via_ordered']} | "
            f"{r['blocked_pool_order']} / {r['blocked_ordered']} |"
        )
    cuts = [100 * (1 - r["ordered_s"] / r["pool_order_s"]) for r in t]
    move_cuts = [100 * (1 - r["ordered_moves_s"] / r["pool_order_moves_s"]) for r in t]
    mins = [r["ordered_s"] / 60 for r in t]
    lines += [
        "",
        f"Median cut of the total {np.median(cuts):.1f} % (of the move time "
        f"{np.median(move_cuts):.1f} %); estimated {np.median(mins):.2f} min for 40 "
        f"configurations against the paper's {PAPER_MINUTES_40} min "
        f"({PAPER_MINUTES_40 / np.median(mins):.1f}x less).",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    load0 = os.getloadavg()
    sp = speed(3 if args.quick else 15, not args.no_progress)
    c = cell()
    pool = generate_pool(ROBOT, ROD, c)
    G = design_rows(MDH, pool.q_rad, c.T_base_W)
    console.print("quality")
    q = quality(G, restarts=5 if args.quick else 20)
    console.print("validation")
    v = validation(4 if args.quick else 20)
    console.print("cell time")
    t = cell_time(2 if args.quick else 5)
    body = tables(sp, q, v, t)
    cmd = shlex.join(
        [
            str(Path(sys.executable).relative_to(ROOT))
            if Path(sys.executable).is_relative_to(ROOT)
            else sys.executable,
            "bench/plan.py",
            *sys.argv[1:],
        ]
    )
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    load1 = os.getloadavg()
    print(body)
    print()
    print(
        f"- {when}; command (from the repository root): `{cmd}` "
        f"({time.perf_counter() - t0:.0f} s); {os.cpu_count()} CPUs, Python "
        f"{platform.python_version()}, numpy {np.__version__}; load average (1 min) "
        f"{load0[0]:.2f} at the start, {load1[0]:.2f} at the end"
    )
    return 0 if sp["same"] else 1


if __name__ == "__main__":
    sys.exit(main())
