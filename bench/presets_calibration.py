"""Per preset: noise-free and paper-noise simulated calibration (validation mean / max before
and after) and the structural error set with what was left out (docs/models.md tables).

    .venv/bin/python bench/presets_calibration.py     # prints the two markdown tables (~1 min)
"""

from __future__ import annotations

import numpy as np

from multical.cli.plan import default_fixture
from multical.identify.calibrate import calibrate
from multical.identify.identifiability import structural_error_set
from multical.kinematics.mdh import fk_tcp
from multical.robots.presets import PRESETS, preset
from multical.robots.rod import Rod
from multical.simulate.session import SimulationNoise, simulate_session, simulate_validation
from multical.validation import accuracy

ROD = Rod(125, 500, 90)


def main() -> None:
    print(
        "| preset | noise-free max error after, mm | paper noise: before mean / max, mm "
        "| after mean / max, mm (median of 5 seeds) |"
    )
    print("|---|---:|---:|---:|")
    for name in PRESETS:
        r = preset(name)
        T = default_fixture(r)
        s0, t0 = simulate_session(r, ROD, T_base_W=T, noise=SimulationNoise(0.0), seed=2)
        q, p = simulate_validation(t0, r, 100, noise_mm=0.0, seed=3)
        nf = accuracy(fk_tcp(calibrate(s0).tcp_mdh, q), p).max_mm
        b = []
        a = []
        for s in range(5):
            ss, tt = simulate_session(
                r, ROD, T_base_W=T, noise=SimulationNoise.paper(), seed=10 + s
            )
            q, p = simulate_validation(tt, r, 100, seed=20 + s)
            b.append(
                (
                    accuracy(fk_tcp(ROD.tcp_mdh(r.mdh), q), p).mean_mm,
                    accuracy(fk_tcp(ROD.tcp_mdh(r.mdh), q), p).max_mm,
                )
            )
            res = calibrate(ss)
            acc = accuracy(fk_tcp(res.tcp_mdh, q), p)
            a.append((acc.mean_mm, acc.max_mm))
        b_mm, a_mm = np.median(b, axis=0), np.median(a, axis=0)
        print(
            f"| {name} | {nf:.1e} | {b_mm[0]:.3f} / {b_mm[1]:.3f} | {a_mm[0]:.3f} / {a_mm[1]:.3f} |"
        )
    print()
    print("| preset | identified (21) | left out: what it equals (with the W pose) |")
    print("|---|---|---|")
    for name in PRESETS:
        r = preset(name)
        es = structural_error_set(ROD.tcp_mdh(r.mdh), r.joint_limits_rad)
        print(
            f"| {name} | {int(es.mask.sum())} | "
            + "; ".join(f"`{k}` {v}" for k, v in es.left_out.items())
            + " |"
        )


if __name__ == "__main__":
    main()
