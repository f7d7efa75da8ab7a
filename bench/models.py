"""Geometric vs compliant model on the simulation study's virtual robots (docs/models.md).

TX90, rod 125-500-90, 40 configurations (8 per fixture position), the paper's device
(3 um sensors, 17.2 um mounting, 20 um table, closed-loop alignment), 0.0005 deg encoders;
each robot as ``multical.simulate.study`` builds it (geometry seeded by (seed, trial, 0),
joint compliance and rod sag on or off); validation: 100 whole-workspace configurations
measured with the 43 um scanner, rigid registration (the paper's score), and against the
noise-free truth. Usage: ``.venv/bin/python bench/models.py [--seeds 20]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import numpy as np

from multical.identify.calibrate import calibrate
from multical.robots.presets import staubli_tx90
from multical.robots.rod import Rod
from multical.simulate.alignment import Alignment
from multical.simulate.robot import JointCompliance, RodSag, VirtualRobot
from multical.simulate.session import (
    PAPER_FIXTURE_W_MM,
    SimulationNoise,
    random_errors,
    simulate_session,
    workspace_configurations,
)
from multical.validation import registered_errors

MODELS: dict[str, dict[str, Any]] = {
    "geometric": {},
    "compliant (sag held at 0.3 mm)": {"model": "compliant"},
    "compliant (sag identified)": {"model": "compliant", "identify_rod_sag": True},
}


def trial(seed: int, effects: bool) -> dict[str, tuple[float, float]]:
    robot, rod = staubli_tx90(), Rod(125.0, 500.0, 90.0)
    errors = random_errors(robot, rod, np.random.default_rng([seed, 0, 0]))
    vr = VirtualRobot(
        robot, rod, errors, JointCompliance() if effects else None, RodSag() if effects else None
    )
    noise = SimulationNoise.paper()
    session, _ = simulate_session(
        virtual=vr,
        per_position=8,
        fixture_W_mm=PAPER_FIXTURE_W_MM,
        noise=noise,
        seed=np.random.default_rng([seed, 0, 1]),
        alignment=Alignment(),
    )
    vrng = np.random.default_rng([seed, 0, 2])
    q = workspace_configurations(robot, 100, vrng, vr.tcp_mdh)
    exact = vr.ball_base_mm(q)
    measured = exact + vrng.normal(0, 0.043, exact.shape)
    out = {}
    for name, kw in MODELS.items():
        pred = calibrate(session, **kw).model_tcp_mm(q)
        out[name] = (
            float(registered_errors(pred, measured).mean()),
            float(registered_errors(pred, exact).mean()),
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    args = ap.parse_args()
    t0 = time.time()
    for effects in (True, False):
        rows = [trial(s, effects) for s in range(args.seeds)]
        label = "on" if effects else "off"
        print(f"\n### Compliance and rod sag {label}\n")
        print("| seed | " + " | ".join(f"{m}: scanner / truth" for m in MODELS) + " |")
        print("|---:|" + "---:|" * len(MODELS))
        for s, r in enumerate(rows):
            cells = " | ".join(f"{r[m][0]:.4f} / {r[m][1]:.4f}" for m in MODELS)
            print(f"| {s} | {cells} |")
        means = {m: [statistics.mean(r[m][i] for r in rows) for i in (0, 1)] for m in MODELS}
        cells = " | ".join(f"**{means[m][0]:.4f}** / {means[m][1]:.4f}" for m in MODELS)
        print(f"| mean | {cells} |")
        g = means["geometric"]
        for m in list(MODELS)[1:]:
            print(
                f"\n{m} vs geometric: scanner {100 * (means[m][0] / g[0] - 1):+.1f} %, "
                f"truth {100 * (means[m][1] / g[1] - 1):+.1f} %"
            )
    print(f"\n{args.seeds} seeds, {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
