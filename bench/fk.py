"""Benchmark: batch forward kinematics of the TX90 (rod folded in) against roboticstoolbox.

Contenders on the same 100 000 random configurations (uniform within the joint limits):
``multical.kinematics.mdh.fk_pose`` (n, 4, 4) and ``fk_tcp`` (n, 3); baseline: the
roboticstoolbox-python ``ETS.eval(q)`` of the same MDH chain, built per link as
``Rz(theta) Rz(q) tz(d) tx(a) Rx(alpha) Ry(beta)`` (for positions, its translation column).
The results must agree to 1e-9 (mm for positions, unitless for the rotation part).

Also today's code (``bench/baseline.py``: the library at its pinned commit, from the git
object store) on the same configurations, interleaved: ``fk_tcp`` against the baseline's
``fk_tcp`` (with the default BLAS threads and with one thread: the baseline's per-link GEMM is
threaded), answers identical to 1e-9 mm; the goal is >= 4 M configurations/s.

Run: ``.venv/bin/python bench/fk.py [--quick]`` (or everything via ``bench/run.py``).
"""

from __future__ import annotations

import argparse
import warnings
from typing import Any

import numpy as np
from _harness import fmt_ratio, openblas, run_rounds
from baseline import BASELINE_COMMIT
from baseline import load as load_baseline

from multical.kinematics.mdh import fk_pose, fk_tcp
from multical.robots import Rod, staubli_tx90

N_CONFIGS = 100_000
ROUNDS = 20
QUICK_ROUNDS = 3
AGREE_TOL = 1e-9
TARGET_SPEEDUP = 2.0
TARGET_TCP_PER_S = 4e6


def build_ets(mdh: np.ndarray) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from roboticstoolbox import ET, ETS
    ets = ETS()  # type: ignore[operator]  # roboticstoolbox's ETS reads as a module to mypy
    for theta, d, a, alpha, beta in mdh:
        ets = ets * ET.Rz(theta) * ET.Rz() * ET.tz(d) * ET.tx(a) * ET.Rx(alpha) * ET.Ry(beta)
    return ets


def configurations(n: int, seed: int = 0) -> np.ndarray:
    lo, hi = staubli_tx90().joint_limits_rad.T
    return np.random.default_rng(seed).uniform(lo, hi, (n, len(lo)))


def main(quick: bool = False, rounds: int | None = None, progress: bool = True) -> dict[str, Any]:
    rounds = rounds or (QUICK_ROUNDS if quick else ROUNDS)
    robot = staubli_tx90()
    mdh = Rod(125.0, 500.0, 90.0).tcp_mdh(robot.mdh)
    ets = build_ets(mdh)
    q = configurations(N_CONFIGS)

    T_ours = fk_pose(mdh, q)
    T_rtb = ets.eval(q)
    p_ours = fk_tcp(mdh, q)
    diff_pos = float(np.max(np.abs(T_ours[:, :3, 3] - T_rtb[:, :3, 3])))
    diff_rot = float(np.max(np.abs(T_ours[:, :3, :3] - T_rtb[:, :3, :3])))
    diff_bottom = float(np.max(np.abs(T_ours[:, 3] - T_rtb[:, 3])))
    diff_tcp = float(np.max(np.abs(p_ours - T_rtb[:, :3, 3])))
    base = load_baseline("kinematics.mdh")
    diff_baseline = float(np.max(np.abs(p_ours - base.fk_tcp(mdh, q))))
    del T_ours, T_rtb, p_ours

    contenders = {
        "fk_pose": lambda qq: fk_pose(mdh, qq),
        "fk_tcp": lambda qq: fk_tcp(mdh, qq),
        "rtb": lambda qq: ets.eval(qq),
        "rtb_tcp": lambda qq: ets.eval(qq)[:, :3, 3].copy(),
        "baseline_fk_tcp": lambda qq: base.fk_tcp(mdh, qq),
    }
    if openblas.threads() is not None:
        # Each link is one (4, 4) @ (4, 3n) GEMM, which OpenBLAS threads; roboticstoolbox is
        # single-threaded C. On a loaded 2-core machine the threaded GEMM can lose badly, so
        # the single-thread times are shown beside the default ones.
        def one_thread(fn: Any) -> Any:
            def run(qq: np.ndarray) -> np.ndarray:
                with openblas.limit(1):
                    return fn(mdh, qq)

            return run

        contenders["fk_pose_1t"] = one_thread(fk_pose)
        contenders["fk_tcp_1t"] = one_thread(fk_tcp)
        contenders["baseline_fk_tcp_1t"] = one_thread(base.fk_tcp)
    timing = run_rounds(contenders, [q], rounds, label="fk", progress=progress)
    speedup = {
        "fk_pose": timing.ratio("rtb", "fk_pose"),
        "fk_tcp": timing.ratio("rtb_tcp", "fk_tcp"),
    }
    if "fk_pose_1t" in contenders:
        speedup["fk_pose_1t"] = timing.ratio("rtb", "fk_pose_1t")
        speedup["fk_tcp_1t"] = timing.ratio("rtb_tcp", "fk_tcp_1t")
    over_baseline = {"fk_tcp": timing.ratio("baseline_fk_tcp", "fk_tcp")}
    if "baseline_fk_tcp_1t" in contenders:
        over_baseline["fk_tcp_vs_1t"] = timing.ratio("baseline_fk_tcp_1t", "fk_tcp")
    return {
        "n_configs": N_CONFIGS,
        "rounds": rounds,
        "ets": str(ets),
        "ms": {n: timing.median_ms(n) for n in contenders},
        "speedup": speedup,
        "over_baseline": over_baseline,
        "baseline_commit": BASELINE_COMMIT,
        "tcp_per_s": {
            n: N_CONFIGS / (timing.median_ms(n) * 1e-3) for n in contenders if "tcp" in n
        },
        "blas_threads": openblas.threads(),
        "max_diff": {
            "position_mm": diff_pos,
            "rotation": diff_rot,
            "bottom_row": diff_bottom,
            "fk_tcp_mm": diff_tcp,
            "fk_tcp_vs_baseline_mm": diff_baseline,
        },
        "agree": max(diff_pos, diff_rot, diff_bottom, diff_tcp, diff_baseline) < AGREE_TOL,
        "targets": {"speedup": TARGET_SPEEDUP, "tcp_per_s": TARGET_TCP_PER_S},
    }


def print_report(res: dict[str, Any]) -> None:
    print(f"TX90 batch FK: {res['n_configs']} configurations, {res['rounds']} interleaved rounds")
    for name, ms in res["ms"].items():
        print(f"  {name:10s} {ms:8.2f} ms per batch (median)")
    for name, r in res["speedup"].items():
        print(f"  speed-up of {name} over roboticstoolbox: {fmt_ratio(r)}")
    for name, r in res["over_baseline"].items():
        print(
            f"  speed-up of {name} over today's fk_tcp ({res['baseline_commit'][:9]}): "
            f"{fmt_ratio(r)}"
        )
    for name, v in res["tcp_per_s"].items():
        print(f"  {name:18s} {v / 1e6:5.2f} M configurations/s")
    d = res["max_diff"]
    print(
        f"  max |diff|: position {d['position_mm']:.1e} mm, rotation {d['rotation']:.1e}, "
        f"fk_tcp {d['fk_tcp_mm']:.1e} mm, vs today {d['fk_tcp_vs_baseline_mm']:.1e} mm; "
        f"agree to {AGREE_TOL:g}: {res['agree']}"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 rounds (smoke run)")
    ap.add_argument("--rounds", type=int, default=None)
    args = ap.parse_args()
    print_report(main(quick=args.quick, rounds=args.rounds))
