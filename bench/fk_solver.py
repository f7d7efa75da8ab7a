"""Benchmark: which forward kinematics for the identification, and which for everything else.

The library had three FKs: the frame walk (``mdh.chain``/``fk_pose``/``fk_tcp``/
``tcp_jacobian``: every link frame, any joints), the point walk (``fk_tcp`` from 256
configurations on: the TCP alone carried back from link N) and the fused small batch
(``kinematics.twists``: FK + the selected Jacobian columns for joints fixed over one
identification, its buffers pooled). The point walk is measured from the library at
:data:`POINT_WALK_COMMIT` (``bench/baseline.py``: loaded from the git object store), the last
commit that had it; the other two are this tree's.

Tables, each measured interleaved in one run (thread CPU time, one BLAS thread):

- **the solver's kinematics** for one 40-reading TX90 session (21 default MDH errors): what
  a solve evaluates, 3 FK + Jacobian and 1 FK at the session's joints (twists: taking a batch
  from the pool and giving it back included); and each evaluation alone;
- **one-off calls** (joints not reused), n = 1 (what the IK iterates on), 40 and 100 000
  configurations: FK and FK + the whole Jacobian. The library's own batches are a few hundred
  configurations at most (validation and candidate sets); 100 000 is ``bench/fk.py``'s.

Same answers: every contender's TCP and Jacobian equal the frame walk's to 1e-9 mm.

Run: ``.venv/bin/python bench/fk_solver.py [--quick]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from _harness import fmt_ratio, openblas, run_rounds
from baseline import load as load_baseline

from multical.identify.parameters import default_error_mask
from multical.kinematics.mdh import fk_tcp, tcp_jacobian
from multical.kinematics.twists import SmallBatch, release, small_batch
from multical.simulate import SimulationNoise, simulate_session

POINT_WALK_COMMIT = "9afe3f712ab8aca84142cc181f2b63989419995c"
"""The last commit whose ``fk_tcp`` switches to the point walk (``mdh._tcp_point_walk``)."""
SEEDS = tuple(range(10))
ROUNDS = 30
QUICK_ROUNDS = 3
AGREE_MM = 1e-9
ONE_OFF_SIZES = (1, 40, 100_000)


def sessions(seeds: tuple[int, ...]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(TCP table with small errors, joints (40, 6), selected columns) per seed."""
    out = []
    for s in seeds:
        session, _ = simulate_session(
            per_position=8, seed=s, noise=SimulationNoise(sensor_mm=0.003)
        )
        mdh = session.tcp_mdh + np.random.default_rng(s).normal(0.0, 1e-3, session.tcp_mdh.shape)
        sel = np.flatnonzero(default_error_mask(session.tcp_mdh).ravel())
        out.append((mdh, session.joints_rad, sel))
    return out


def frame_walk_fkj(mdh: np.ndarray, q: np.ndarray, sel: np.ndarray, out: np.ndarray) -> None:
    """The frame walk's TCP Jacobian, its selected columns into the solver's (3n, k) layout."""
    _, J = tcp_jacobian(mdh, q)
    out[:] = J[:, :, sel].reshape(out.shape)


def solver_contenders(point_walk: Callable[..., np.ndarray]) -> dict[str, Any]:
    def twists(case: Any) -> None:
        mdh, q, sel = case
        out = np.empty((3 * len(q), len(sel)))
        batch = small_batch(q, sel)
        for _ in range(3):
            batch.tcp_jacobian(mdh, out)
        batch.tcp(mdh)
        release(batch)

    def frame_walk(case: Any) -> None:
        mdh, q, sel = case
        out = np.empty((3 * len(q), len(sel)))
        for _ in range(3):
            frame_walk_fkj(mdh, q, sel, out)
        fk_tcp(mdh, q)

    def point_walk_fk(case: Any) -> None:
        mdh, q, sel = case
        out = np.empty((3 * len(q), len(sel)))
        for _ in range(3):
            frame_walk_fkj(mdh, q, sel, out)
        point_walk(mdh, q)

    pooled: dict[int, SmallBatch] = {}

    def batch_of(case: Any) -> SmallBatch:
        key = id(case[1])
        if key not in pooled:
            pooled[key] = SmallBatch(len(case[1]), case[1].shape[1], case[2]).set_joints(case[1])
        return pooled[key]

    return {
        "solve: twists": twists,
        "solve: frame walk": frame_walk,
        "solve: frame walk, point-walk FK": point_walk_fk,
        "FK: twists": lambda c: batch_of(c).tcp(c[0]),
        "FK: frame walk": lambda c: fk_tcp(c[0], c[1]),
        "FK: point walk": lambda c: point_walk(c[0], c[1]),
        "FK + J: twists": lambda c: batch_of(c).tcp_jacobian(
            c[0], np.empty((3 * len(c[1]), len(c[2])))
        ),
        "FK + J: frame walk": lambda c: frame_walk_fkj(
            c[0], c[1], c[2], np.empty((3 * len(c[1]), len(c[2])))
        ),
    }


def one_off_contenders(point_walk: Callable[..., np.ndarray]) -> dict[str, Any]:
    every = np.arange(30)

    def twists_fk(c: Any) -> np.ndarray:
        return SmallBatch(len(c[1]), 6, every).set_joints(c[1]).tcp(c[0])

    def twists_fkj(c: Any) -> np.ndarray:
        out = np.empty((3 * len(c[1]), 30))
        return SmallBatch(len(c[1]), 6, every).set_joints(c[1]).tcp_jacobian(c[0], out)

    return {
        "FK: frame walk": lambda c: fk_tcp(c[0], c[1]),
        "FK: point walk": lambda c: point_walk(c[0], c[1]),
        "FK: twists, new batch": twists_fk,
        "FK + J: frame walk": lambda c: tcp_jacobian(c[0], c[1]),
        "FK + J: twists, new batch": twists_fkj,
    }


def check_answers(cases: list[Any], point_walk: Callable[..., np.ndarray]) -> float:
    """Largest difference of any contender's TCP or Jacobian from the frame walk's, mm."""
    worst = 0.0
    for mdh, q, sel in cases:
        p, J = tcp_jacobian(mdh, q)
        Jsel = J[:, :, sel].reshape(3 * len(q), len(sel))
        out = np.empty_like(Jsel)
        batch = SmallBatch(len(q), q.shape[1], sel).set_joints(q)
        p_tw = batch.tcp_jacobian(mdh, out)
        for got in (p_tw - p, out - Jsel, point_walk(mdh, q) - p, fk_tcp(mdh, q) - p):
            worst = max(worst, float(np.abs(got).max()))
    return worst


def main(quick: bool = False, rounds: int | None = None, progress: bool = True) -> dict[str, Any]:
    rounds = rounds or (QUICK_ROUNDS if quick else ROUNDS)
    point_walk = load_baseline("kinematics.mdh", POINT_WALK_COMMIT)._tcp_point_walk
    cases = sessions(SEEDS[:3] if quick else SEEDS)
    rng = np.random.default_rng(1)
    mdh0 = cases[0][0]
    one_off = {  # several calls per round where they are short, so a round's median means something
        n: [(mdh0, rng.uniform(-np.pi, np.pi, (n, 6))) for _ in range(20 if n < 1000 else 1)]
        for n in ONE_OFF_SIZES
    }
    one_off_cases = [c for n in ONE_OFF_SIZES for c in one_off[n]]
    worst = max(
        check_answers(cases, point_walk),
        check_answers([(m, q, np.arange(30)) for m, q in one_off_cases], point_walk),
    )
    with openblas.limit(1):
        solver = run_rounds(
            solver_contenders(point_walk),
            cases,
            rounds,
            label="solver's kinematics",
            progress=progress,
            clock=time.thread_time_ns,
        )
        per_size = {
            n: run_rounds(
                one_off_contenders(point_walk),
                one_off[n],
                max(3, rounds // (10 if n > 1000 else 1)),
                label=f"one-off, n = {n}",
                progress=progress,
                clock=time.thread_time_ns,
            )
            for n in ONE_OFF_SIZES
        }
    return {
        "rounds": rounds,
        "sessions": len(cases),
        "solver": solver,
        "one_off": per_size,
        "max_diff_mm": worst,
        "agree": worst < AGREE_MM,
    }


def print_report(res: dict[str, Any]) -> None:
    solver = res["solver"]
    print(
        f"The solver's kinematics, 40-reading TX90 sessions ({res['sessions']}), "
        f"{res['rounds']} interleaved rounds, thread CPU, 1 BLAS thread"
    )
    print("| contender | us | frame walk / contender |")
    print("| --- | ---: | ---: |")
    for name in solver.times:
        base = (
            "solve: frame walk"
            if name.startswith("solve")
            else ("FK: frame walk" if name.startswith("FK:") else "FK + J: frame walk")
        )
        r = solver.ratio(base, name)
        print(f"| {name} | {solver.median_ms(name) * 1e3:.1f} | {fmt_ratio(r)} |")
    print()
    print("One-off calls (new joints every call), us; ratio frame walk / contender")
    print("| n | contender | us | frame walk / contender |")
    print("| ---: | --- | ---: | ---: |")
    for n, timing in res["one_off"].items():
        for name in timing.times:
            base = "FK: frame walk" if name.startswith("FK:") else "FK + J: frame walk"
            r = timing.ratio(base, name)
            print(f"| {n} | {name} | {timing.median_ms(name) * 1e3:.1f} | {fmt_ratio(r)} |")
    print()
    print(
        f"same answers: max |difference| {res['max_diff_mm']:.1e} mm (< {AGREE_MM:g}: "
        f"{res['agree']})"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 sessions, 3 rounds (smoke run)")
    ap.add_argument("--rounds", type=int, default=None)
    args = ap.parse_args()
    print_report(main(quick=args.quick, rounds=args.rounds))
