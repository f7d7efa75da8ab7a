"""Is the UR10's residual periodic in single joint angles? (docs/realdata.md, the floor)

Strain-wave gears have a kinematic transmission error periodic in the joint angle (1 and 2
cycles per output revolution, and 2 cycles per wave-generator revolution: about 2 x 101 per
output revolution for a UR joint), and an encoder's eccentricity gives 1 cycle per revolution.
A nearest-neighbour correction in 6-D joint space at the data's spacing (~0.145 rad) cannot see
an error with a period of a few degrees in one joint; a periodogram of that joint's error
against its angle can.

The probe, on the calibration pool of split ``--seed`` of series C only (the 1,000 test poses
are never read):

1. The best model class of docs/realdata.md (poses, compliant (lumped), unweighted) fitted on
   the 1,773 pool poses; its residual per pose: the probe origin's position (mm) and its
   orientation (rad), both carried from the tracker frame I into the robot base frame.
2. Each pose's 6-D residual mapped to joint-angle errors ``dq`` (rad): ``J(q) dq = -r`` with
   ``J`` the 6 x 6 joint Jacobian of the probe frame (position mm/rad, orientation rad/rad,
   base frame) at the fitted model (``r`` is predicted - measured, so ``dq`` is the turn that
   would move the prediction onto the measurement). Poses near a singularity (condition
   number of the scaled Jacobian above ``--max-cond``) are left out.
3. For each joint j, the Lomb-Scargle periodogram of ``dq_j`` against ``q_j`` at
   ``--k-min`` .. ``--k-max`` cycles per revolution (angular frequency k per rad: the term
   ``sin(k q_j)``), step ``--k-step``; power normalised (the fraction of ``dq_j``'s variance a
   single sinusoid at k explains).
4. Significance: ``--permutations`` shuffles of ``dq_j`` against ``q_j`` give the null
   distribution of the *largest* normalised power over the whole band (family-wise: it
   accounts for the thousands of frequencies looked at); a peak's p-value is the fraction of
   shuffles whose maximum reaches it. Also the amplitude of the best-fitting sinusoid (mrad)
   and, for a feel, what it moves the probe by (mm, times the joint's median lever). Then per
   band (``BANDS``: 0.5-60, 60-150 and 150-250 cycles/rev, the last holding 2 per
   wave-generator revolution) the largest power against the shuffles' band maximum.

``--harmonics K`` probes what is left after the geometric model with harmonics 1..K of every
joint (bench/realdata.py's harmonic candidates, prior 0.1 mrad) instead.

Run: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/ur10_periodic.py [--data DIR]`` (a few
minutes on one core). Prints Markdown tables.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from multical.identify.compliance import joint_harmonics, tracker_compliance
from multical.identify.tracker import TrackerResult, calibrate_tracker
from multical.io.realdata import ipa_ur10_landgraf2021, realdata_root
from multical.kinematics.mdh import THETA, chain, jacobian_from_chain
from multical.measurement.tracker import TrackerSession

Array = NDArray[np.float64]
REPO = Path(__file__).resolve().parent.parent
ROT_SCALE_MM = 1000.0
"""A rad of orientation counts as this many mm when judging a Jacobian's conditioning (the
arm's reach)."""


def pool_session(root: Path, seed: int, series: str = "C") -> TrackerSession:
    """Series C's calibration pool of split ``seed`` (bench/realdata.py's split: the first
    1,000 of the seeded permutation are the test poses and are not returned); another series
    whole (other days: never scored on)."""
    c = ipa_ur10_landgraf2021(root / "ipa_ur10_landgraf2021", series)
    if series != "C":
        return c
    order = np.random.default_rng(seed).permutation(c.n_readings)
    return c.subset(order[1000:])


HARMONIC_PRIOR_RAD = 1e-4
"""The prior on the harmonic coefficients with ``--harmonics`` (bench/realdata.py's)."""


def best_fit(pool: TrackerSession, harmonics: int = 0) -> TrackerResult:
    """The best model class of docs/realdata.md's floor table before the harmonics (poses,
    compliant (lumped)), or with ``harmonics`` > 0 the geometric model with harmonics
    1..``harmonics`` of every joint (what is left after them)."""
    if harmonics:
        joints = tuple(range(1, pool.robot.n_joints + 1))
        ks = tuple(range(1, harmonics + 1))
        comp = joint_harmonics(pool.robot.model, joints, ks, HARMONIC_PRIOR_RAD)
    else:
        comp = tracker_compliance(pool.robot.model, "lumped")
    return calibrate_tracker(pool, compliance=comp)


def joint_jacobian_base(res: TrackerResult, q_rad: Array) -> Array:
    """(n, 6, N) the probe frame's joint Jacobian in the base frame at the fitted model:
    rows 0-2 the origin's velocity (mm/rad), rows 3-5 the angular velocity (rad/rad)."""
    mdh = np.asarray(res.robot.mdh, dtype=float)
    N = mdh.shape[0]
    q = np.atleast_2d(q_rad)
    if res.compliance is not None:
        q = q + res.compliance.deflection_rad(res.nominal.mdh, q, res.compliance_c)
    p = res.target_frameN_mm
    tool = [math.atan2(p[1], p[0]), p[2], math.hypot(p[0], p[1]), 0.0, 0.0]
    ch = chain(np.vstack([mdh, tool]), np.hstack([q, np.zeros((len(q), 1))]))
    J_pos = jacobian_from_chain(ch)[THETA : 5 * N : 5]  # (N, 3, n)
    J_rot = ch.frames[:N, :, :, 2]  # joint axis z_{j-1}, (N, 3, n)
    return np.transpose(np.concatenate([J_pos, J_rot], axis=1), (2, 1, 0))


def joint_errors_rad(
    res: TrackerResult, pool: TrackerSession, max_cond: float
) -> tuple[Array, NDArray[np.bool_]]:
    """(n, N) the joint-angle errors (rad) that explain each pose's residual, and the mask of
    the poses whose scaled Jacobian's condition number is at most ``max_cond``."""
    assert res.residual_rot_rad is not None
    R_base_I = res.T_base_I[:3, :3]
    r = np.hstack([res.residual_I_mm @ R_base_I.T, res.residual_rot_rad @ R_base_I.T])
    J = joint_jacobian_base(res, pool.joints_rad)
    scale = np.array([1.0, 1.0, 1.0, ROT_SCALE_MM, ROT_SCALE_MM, ROT_SCALE_MM])
    Js = J * scale[None, :, None]
    ok = np.linalg.cond(Js) <= max_cond
    dq = np.linalg.solve(Js, -(r * scale)[:, :, None])[:, :, 0]
    return dq, ok


def periodogram(q: Array, y: Array, k: Array) -> Array:
    """Normalised Lomb-Scargle power (fraction of y's variance, mean removed) of y against q at
    angular frequencies k (cycles per revolution), (len(k),); ``y`` may be (m, n) for m series
    at once -> (m, len(k))."""
    from scipy.signal import lombscargle

    Y = np.atleast_2d(y)
    Y = Y - Y.mean(axis=1, keepdims=True)
    out = np.empty((len(Y), len(k)))
    for i, yi in enumerate(Y):
        # unnormalised power P = (A^2 n / 4)-type sums; normalise by the variance times n / 2
        out[i] = lombscargle(q, yi, k) / (0.5 * float(yi @ yi))
    return out if np.ndim(y) == 2 else out[0]


def sinusoid_mrad(q: Array, y: Array, k: float) -> float:
    """The amplitude (mrad) of the least-squares sinusoid at k cycles per revolution (with a
    mean), y in rad."""
    A = np.column_stack([np.sin(k * q), np.cos(k * q), np.ones_like(q)])
    c, *_ = np.linalg.lstsq(A, y, rcond=None)
    return 1e3 * float(np.hypot(c[0], c[1]))


BANDS = ((0.5, 60.0), (60.0, 150.0), (150.0, 250.0))
"""Cycles per revolution: the low band (encoder eccentricity and the gear's 1 and 2 per output
revolution, and whatever else is slow), a middle band, and the band of 2 per wave-generator
revolution (about 2 x 101 for a UR joint)."""


def probe(
    root: Path,
    seed: int,
    k_grid: Array,
    permutations: int,
    max_cond: float,
    top: int,
    series: str = "C",
    harmonics: int = 0,
) -> list[str]:
    pool = pool_session(root, seed, series)
    res = best_fit(pool, harmonics)
    dq, ok = joint_errors_rad(res, pool, max_cond)
    q = pool.joints_rad[ok]
    dq = dq[ok]
    # robust trim: a pose whose joint error is beyond 6 robust sigmas in any joint is left out
    med = np.median(dq, axis=0)
    mad = 1.4826 * np.median(np.abs(dq - med), axis=0)
    keep = np.all(np.abs(dq - med) <= 6 * mad, axis=1)
    q, dq = q[keep], dq[keep]
    rms = res.residual_stats()["rms_mm"]
    what = (
        "poses, compliant (lumped)"
        if not harmonics
        else f"poses, harmonics 1-{harmonics} (prior {1e3 * HARMONIC_PRIOR_RAD:g} mrad)"
    )
    lines = [
        (f"Series C, split {seed}, calibration pool only" if series == "C" else f"Series {series}")
        + f" ({pool.n_readings} poses; "
        f"{int(ok.sum())} with a joint Jacobian of condition <= {max_cond:g}, "
        f"{len(q)} after a 6-MAD trim). Model: {what}, unweighted; "
        f"training rms {rms:.3f} mm. Frequencies {k_grid[0]:g}..{k_grid[-1]:g} cycles/rev, "
        f"step {k_grid[1] - k_grid[0]:g}; {permutations} permutations.",
        "",
        "| joint | q span deg | dq rms mrad | peak k (cycles/rev) | power | amplitude mrad "
        "| permutation p (band max) | null max power p50 / p95 | next peaks k (power) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    band_rows = [
        "",
        "Per band: the largest power, its k, and its permutation p against the band's maximum:",
        "",
        "| joint | " + " | ".join(f"{lo:g}-{hi:g} cycles/rev" for lo, hi in BANDS) + " |",
        "|---" * (len(BANDS) + 1) + "|",
    ]
    rng = np.random.default_rng(seed)
    J = joint_jacobian_base(res, q)
    in_band = [(k_grid >= lo) & (k_grid < hi) for lo, hi in BANDS]
    for j in range(q.shape[1]):
        qj, yj = q[:, j], dq[:, j]
        P = periodogram(qj, yj, k_grid)
        null_P = np.array(
            [periodogram(qj, rng.permutation(yj), k_grid) for _ in range(permutations)]
        )  # (permutations, len(k))
        null = null_P.max(axis=1)
        order = np.argsort(-P)
        peaks: list[int] = []
        resolution = 2 * math.pi / max(float(np.ptp(qj)), 1e-9)  # cycles/rev of one period
        for i in order:
            if all(abs(k_grid[i] - k_grid[p]) > resolution for p in peaks):
                peaks.append(int(i))
            if len(peaks) == top:
                break
        i0 = peaks[0]
        pval = (1 + int((null >= P[i0]).sum())) / (1 + permutations)
        amp = sinusoid_mrad(qj, yj, float(k_grid[i0]))
        lever = float(np.median(np.linalg.norm(J[:, :3, j], axis=1)))
        nxt = ", ".join(f"{k_grid[p]:.1f} ({P[p]:.3f})" for p in peaks[1:])
        lines.append(
            f"| {j + 1} | {math.degrees(float(np.ptp(qj))):.0f} | {1e3 * yj.std():.3f} | "
            f"{k_grid[i0]:.1f} | {P[i0]:.3f} | {amp:.3f} ({amp * lever / 1e3:.3f} mm at "
            f"{lever:.0f} mm) | {pval:.3f} | {np.median(null):.3f} / "
            f"{np.percentile(null, 95):.3f} | {nxt} |"
        )
        cells = []
        for band in in_band:
            ib = np.flatnonzero(band)[np.argmax(P[band])]
            pb = (1 + int((null_P[:, band].max(axis=1) >= P[ib]).sum())) / (1 + permutations)
            cells.append(f"{P[ib]:.3f} at {k_grid[ib]:.1f} (p {pb:.3f})")
        band_rows.append(f"| {j + 1} | " + " | ".join(cells) + " |")
    return lines + band_rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--data", help="folder holding the data sets (default: see bench/realdata.py)")
    p.add_argument("--seed", type=int, default=0, help="the split (bench/realdata.py's seeds)")
    p.add_argument("--k-min", type=float, default=0.5)
    p.add_argument("--k-max", type=float, default=250.0)
    p.add_argument("--k-step", type=float, default=0.1)
    p.add_argument("--permutations", type=int, default=100)
    p.add_argument("--max-cond", type=float, default=1e3)
    p.add_argument("--series", default="C", help="C: the split's pool; A, B, D: the series whole")
    p.add_argument(
        "--harmonics", type=int, default=0, help="K > 0: the residual after harmonics 1..K"
    )
    p.add_argument("--top", type=int, default=4, help="peaks listed per joint")
    args = p.parse_args(argv)
    root = Path(args.data) if args.data else realdata_root(REPO)
    if not (root / "ipa_ur10_landgraf2021").is_dir():
        print(f"no UR10 data at {root}: set --data or $MULTICAL_REALDATA", file=sys.stderr)
        return 2
    k = np.arange(args.k_min, args.k_max + 1e-9, args.k_step)
    lines = probe(
        root, args.seed, k, args.permutations, args.max_cond, args.top, args.series, args.harmonics
    )
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
