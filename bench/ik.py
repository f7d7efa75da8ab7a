"""IK for any 6R: the closed form against the general solver, per configuration.

    .venv/bin/python bench/ik.py            # prints the markdown tables
    .venv/bin/python bench/ik.py --quick    # fewer rounds (smoke run)

Run from the repository root. For every preset with a spherical wrist, the closed form
(``multical.planning.ik6r.solve_closed_form``: every branch, refined on the table) and the
general solver (``solve_general``: damped least squares from 96 seeds, polished, clustered)
solve the same 20 targets (FK of random joints within the limits), interleaved rounds, time
per target configuration; the ratio is general / closed form. The URs have only the general
solver. Also the branches found per target (min / median / max) and the largest FK error of
any solution. ``--pools``: the time to generate each preset's measurement pool (default grid,
default fixture for its reach) against the TX90's, one run each.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import shlex
import sys
import time

import numpy as np
from _harness import console, fmt_ratio, run_rounds

from multical.kinematics.mdh import fk_pose
from multical.planning import ik6r
from multical.robots.presets import PRESETS, preset

N_TARGETS = 20


def _case(name: str) -> tuple[np.ndarray, np.ndarray]:
    r = preset(name)
    q = np.random.default_rng(18).uniform(
        r.joint_limits_rad[:, 0], r.joint_limits_rad[:, 1], (N_TARGETS, 6)
    )
    return r.mdh, fk_pose(r.mdh, q)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--pools", action="store_true", help="only the pool generation times")
    args = ap.parse_args()
    if args.pools:
        pool_times()
        return
    rounds = 2 if args.quick else 5
    out = console
    rows = []
    for name in PRESETS:
        mdh, T = _case(name)
        spherical = ik6r.structure(mdh).spherical
        contenders = {"general": lambda c: ik6r.solve_general(*c)}
        if spherical:
            contenders["closed"] = lambda c: ik6r.solve_closed_form(*c)
        res = run_rounds(contenders, [(mdh, T)], rounds, label=name, progress=False)
        b = ik6r.solve(mdh, T)
        dp, _ = ik6r.fk_check(mdh, T, b)
        counts = f"{b.count.min()} / {int(np.median(b.count))} / {b.count.max()}"
        gen_ms = res.median_ms("general") / N_TARGETS
        if spherical:
            cf_ms = res.median_ms("closed") / N_TARGETS
            ratio = fmt_ratio(res.ratio("general", "closed"))
            rows.append(
                f"| {name} | closed form | {cf_ms:.2f} ms | {gen_ms:.1f} ms | **{ratio}** "
                f"| {counts} | {dp:.1e} |"
            )
        else:
            rows.append(f"| {name} | general | | {gen_ms:.1f} ms | | {counts} | {dp:.1e} |")
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    out.print(
        f"Run of {when}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}, "
        f"Python {platform.python_version()}, `{shlex.join(['python', *sys.argv])}`\n"
    )
    print(
        "| preset | solver | closed form per target | general per target | general / closed "
        "| branches per target (min / median / max) | max FK error of any solution, mm |"
    )
    print("| --- | --- | ---: | ---: | ---: | --- | ---: |")
    print("\n".join(rows))


def pool_times() -> None:
    """Wall time of ``generate_pool`` per preset (default grid: 5 positions x 120 directions
    and rolls x 8 branches), one run each after the TX90's, whose time is the baseline."""
    from multical.cli.plan import _cell
    from multical.planning.pool import generate_pool
    from multical.robots.rod import Rod

    rod = Rod(125, 500, 90)
    print("| preset | IK | pool size / candidates | time | vs the TX90's |")
    print("| --- | --- | ---: | ---: | ---: |")
    base = None
    for name in PRESETS:
        robot = preset(name)
        cell = _cell(None, None, robot)
        t0 = time.perf_counter()
        pool = generate_pool(robot, rod, cell)
        dt_s = time.perf_counter() - t0
        base = base or dt_s
        kind = (
            "TX90 closed form"
            if name == "staubli_tx90"
            else (
                "closed form"
                if ik6r.structure(rod.tcp_mdh(robot.mdh)).spherical
                else "general (32 seeds)"
            )
        )
        print(
            f"| {name} | {kind} | {len(pool)} / {pool.candidates} | {dt_s:.1f} s "
            f"| {dt_s / base:.1f}x |",
            flush=True,
        )


if __name__ == "__main__":
    main()
