"""``multical simulate``: one simulated session, or a study (compare / rods / positions).

``multical simulate -o S.json`` writes a session with known truth (as before);
``multical simulate compare|rods|positions`` runs a study over a process pool and writes
``<study>-trials.csv``, ``<study>-summary.csv`` and PNG plots to the output folder.
"""

from __future__ import annotations

import argparse
import csv
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rich.table import Table

from multical.cli import render
from multical.io.csvfiles import write_validation_csv
from multical.measurement.errors import InputError


def cmd_simulate(args: argparse.Namespace) -> int:
    from multical.robots.rod import Rod
    from multical.simulate import (
        Alignment,
        SimulationNoise,
        paper_virtual_robot,
        simulate_session,
        simulate_validation,
    )

    if not args.output:
        raise InputError(
            "-o/--output",
            "is required to write a session (or run a study: multical simulate compare)",
        )
    rod = Rod(*args.rod)
    noise = SimulationNoise(
        args.sensor_sigma_mm, float(np.deg2rad(args.encoder_sigma_deg)), args.datum_sigma_mm
    )
    from multical.cli.plan import _robot, default_fixture

    robot = _robot(args.robot)  # a preset, robot file or URDF
    other = robot.model != "staubli_tx90"
    if args.realistic and other:
        raise InputError("--realistic", "models the TX90's compliance; use it with --robot tx90")
    if other:
        session, truth = simulate_session(
            robot,
            rod,
            per_position=args.per_position,
            noise=noise,
            seed=args.seed,
            T_base_W=default_fixture(robot),
        )
    elif args.realistic:
        rng = np.random.default_rng(args.seed)
        session, truth = simulate_session(
            per_position=args.per_position,
            noise=SimulationNoise.paper(),
            seed=rng,
            virtual=paper_virtual_robot(rng, rod=rod),
            alignment=Alignment(),
        )
    else:
        session, truth = simulate_session(
            rod=rod, per_position=args.per_position, noise=noise, seed=args.seed
        )
    session.save(args.output)
    msg = f"wrote {session.n_readings} readings to {args.output}"
    if args.validation:
        q, p = simulate_validation(truth, session.robot, args.validation_count, seed=args.seed + 1)
        write_validation_csv(args.validation, np.rad2deg(q), p)
        msg += f"; {len(q)} validation configurations to {args.validation}"
    render.console().print(msg)
    return 0


# --- studies ------------------------------------------------------------------------------


def _check(args: argparse.Namespace) -> None:
    if args.trials < 1:
        raise InputError("--trials", f"is {args.trials}; give at least 1")
    if args.workers < 1:
        raise InputError("--workers", f"is {args.workers}; give at least 1")


def _run(specs: list[Any], args: argparse.Namespace, title: str) -> list[dict[str, Any]]:
    from multical.simulate.study import run_trials

    c = render.console()
    t0 = time.perf_counter()
    with render.progress() as progress:
        task = progress.add_task(title, total=len(specs))
        rows = run_trials(specs, args.workers, lambda k: progress.advance(task, k))
    c.print(f"{len(specs)} trials in {time.perf_counter() - t0:.1f} s on {args.workers} workers")
    return rows


def _write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def _finish(
    study: str, rows: list[dict[str, Any]], args: argparse.Namespace, plot: Any
) -> list[dict[str, Any]]:
    from multical.simulate.study import summarise

    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(rows)
    _write_csv(out / f"{study}-trials.csv", rows)
    _write_csv(out / f"{study}-summary.csv", summary)
    pngs = plot(summary, out)
    render.console().print(
        f"wrote {out / f'{study}-trials.csv'}, {out / f'{study}-summary.csv'}, "
        + ", ".join(str(p) for p in pngs)
    )
    return summary


def _table(title: str, columns: list[str], rows: list[list[str]]) -> None:
    t = Table(title=title)
    for i, col in enumerate(columns):
        t.add_column(col, justify="left" if i == 0 else "right")
    for r in rows:
        t.add_row(*r)
    render.console().print(t)


def cmd_compare(args: argparse.Namespace) -> int:
    from multical.simulate.paper import TABLE4_MEAN_MM
    from multical.simulate.plots import LABELS, plot_compare
    from multical.simulate.study import compare_specs

    _check(args)
    if args.quick:
        specs = compare_specs(
            args.trials,
            args.seed,
            (0.01,),
            (0.001,),
            (20, 40),
            methods=args.methods,
            one_dm_factor=args.one_dm_factor,
        )
    else:
        specs = compare_specs(
            args.trials, args.seed, methods=args.methods, one_dm_factor=args.one_dm_factor
        )
    rows = _run(specs, args, "compare: five methods")
    summary = _finish("compare", rows, args, plot_compare)
    for study, unit in (
        ("sigma1", "sigma1 mm"),
        ("sigma2", "sigma2 deg"),
        ("configurations", "configurations"),
    ):
        rs = [s for s in summary if s["study"] == study]
        settings = list(dict.fromkeys(s["setting"] for s in rs))
        methods = list(dict.fromkeys(s["method"] for s in rs))
        table = []
        for m in methods:
            cells = []
            for st in settings:
                s = next(x for x in rs if x["method"] == m and x["setting"] == st)
                cells.append(f"{s['mean_mm']:.4f} ({s['vs_multical']:.2f})")
            table.append([LABELS[m], *cells])
        _table(
            f"Mean error (mm) against {unit}, ideal robot (ratio to MultiCal)",
            ["method", *settings],
            table,
        )
    rs = [s for s in summary if s["study"] == "table4"]
    _table(
        "Table 4 devices on the realistic robot: mean / max / std (mm), paper mean beside",
        ["device", "n", "mean", "max", "std", "paper mean"],
        [
            [
                LABELS[s["method"]],
                s["setting"],
                f"{s['mean_mm']:.4f}",
                f"{s['max_mm']:.4f}",
                f"{s['std_mm']:.4f}",
                f"{TABLE4_MEAN_MM.get((s['method'], int(s['setting'])), float('nan')):.3f}",
            ]
            for s in rs
        ],
    )
    return 0


def cmd_rods(args: argparse.Namespace) -> int:
    from multical.simulate.paper import TABLE3_MEAN_MM
    from multical.simulate.plots import plot_rods
    from multical.simulate.study import PAPER_RODS, ROD_SETTINGS, rods_specs

    _check(args)
    rods = PAPER_RODS[:: 3 if args.quick else 1]
    specs = rods_specs(args.trials, args.seed, rods, selection=args.select)
    rows = _run(specs, args, "rods: Table 3")
    summary = _finish("rods", rows, args, plot_rods)
    by = {(s["rod"], s["setting"]): s for s in summary}
    table = []
    for rod in dict.fromkeys(s["rod"] for s in summary):
        cells = []
        for setting in ROD_SETTINGS:
            s = by[(rod, setting)]
            cells += [f"{s['mean_mm']:.4f}", f"{s['max_mm']:.4f}"]
        table.append([rod, *cells, f"{TABLE3_MEAN_MM.get(rod, float('nan')):.3f}"])
    _table(
        f"MultiCal per rod, 30 configurations ({args.select}), mean / max vs the true ball, mm",
        ["rod", "rigid mean", "max", "device mean", "max", "+ sag mean", "max", "paper mean"],
        table,
    )
    return 0


def cmd_positions(args: argparse.Namespace) -> int:
    from multical.simulate.plots import plot_positions
    from multical.simulate.study import positions_specs

    _check(args)
    specs = positions_specs(args.trials, args.seed, selection=args.select)
    rows = _run(specs, args, "positions: 1-5")
    summary = _finish("positions", rows, args, plot_positions)
    by = {(s["study"], s["setting"]): s for s in summary}
    _table(
        "MultiCal against the number of fixture positions (30 configurations in all), "
        "mean / max vs the true ball, mm",
        ["positions", "sensor only mean", "max", "device mean", "max", "median", "std"],
        [
            [
                p,
                f"{by[('positions-ideal', p)]['mean_mm']:.4g}",
                f"{by[('positions-ideal', p)]['max_mm']:.4g}",
                f"{by[('positions', p)]['mean_mm']:.4g}",
                f"{by[('positions', p)]['max_mm']:.4g}",
                f"{by[('positions', p)]['median_mm']:.4g}",
                f"{by[('positions', p)]['std_mm']:.4g}",
            ]
            for p in ("1", "2", "3", "4", "5")
        ],
    )
    return 0


def _study_options(p: argparse.ArgumentParser, trials: int) -> None:
    p.add_argument("--trials", type=int, default=trials, help="virtual robots per setting")
    # SUPPRESS: an absent --seed keeps the parent's (`multical simulate --seed 5 compare`).
    p.add_argument(
        "--seed",
        type=int,
        default=argparse.SUPPRESS,
        help="the same seed gives identical tables (default 0)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="processes in the pool (default: up to 2)",
    )
    p.add_argument(
        "-o", "--out-dir", dest="out_dir", default="simulation", help="folder for CSV and PNG"
    )
    p.add_argument("--quick", action="store_true", help="fewer settings (a smoke run)")


def _select_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--select",
        choices=["random", "d-optimal"],
        default="random",
        help="MultiCal configurations: random, or greedy D-optimal from a pool (DETMAX stand-in)",
    )


def register(sub: Any) -> None:
    """Add ``simulate`` and its study subcommands to the CLI's subparsers."""
    from multical.simulate.methods import METHODS

    si = sub.add_parser(
        "simulate",
        help="a simulated TX90 session (and validation set), or a study: compare/rods/positions",
    )
    si.add_argument("-o", "--output", help="write the session JSON here")
    si.add_argument("--validation", help="also write a validation CSV here")
    si.add_argument("--validation-count", type=int, default=100)
    si.add_argument("--per-position", type=int, default=8)
    si.add_argument(
        "--rod",
        type=float,
        nargs=3,
        default=[125.0, 500.0, 90.0],
        metavar=("L1_MM", "L2_MM", "GAMMA_DEG"),
    )
    si.add_argument("--sensor-sigma-mm", type=float, default=0.003)
    si.add_argument("--encoder-sigma-deg", type=float, default=0.0)
    si.add_argument("--datum-sigma-mm", type=float, default=0.0)
    si.add_argument(
        "--realistic",
        action="store_true",
        help="the paper's hardware: compliance, rod sag, mounting/table errors, alignment",
    )
    si.add_argument("--seed", type=int, default=0)
    si.add_argument(
        "--robot", default="tx90", help="preset (tx90, kr16, ur5e, ...), robot file or URDF"
    )
    si.set_defaults(func=cmd_simulate)
    studies = si.add_subparsers(dest="study", metavar="STUDY")

    c = studies.add_parser("compare", help="five methods against sigma1, sigma2, n (Fig. S3)")
    _study_options(c, trials=50)
    c.add_argument(
        "--methods", nargs="+", choices=METHODS, default=list(METHODS), help="methods to run"
    )
    c.add_argument(
        "--one-dm-factor",
        type=int,
        default=3,
        help="1DM configurations per configuration of the others (3: equal scalar readings)",
    )
    c.set_defaults(func=cmd_compare)
    r = studies.add_parser("rods", help="MultiCal with the ten rods of Table 3, sag off/on")
    _study_options(r, trials=60)
    _select_option(r)
    r.set_defaults(func=cmd_rods)
    p = studies.add_parser("positions", help="MultiCal with 1-5 fixture positions")
    _study_options(p, trials=50)
    _select_option(p)
    p.set_defaults(func=cmd_positions)
