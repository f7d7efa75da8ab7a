"""Side experiments behind docs/simulation.md (not timing benchmarks).

    .venv/bin/python bench/simulate.py      # about 10 s on 2 cores

1. Does choosing configurations well close MultiCal's gap to 3DM? Random against greedy
   D-optimal (from a pool of 200) for both, sigma1 = 0.01 mm, ideal robot, 15 robots.
2. CPA's error against the points per joint (sigma1 = 0.01 mm, 10 robots).
"""

from __future__ import annotations

import numpy as np

from multical.identify.calibrate import calibrate
from multical.identify.parameters import POSE_NAMES, default_error_mask, error_names
from multical.identify.solver import solve
from multical.kinematics.mdh import fk_tcp
from multical.kinematics.transforms import apply_T, inv_T
from multical.robots import Rod, staubli_tx90
from multical.simulate import (
    PAPER_FIXTURE_W_MM,
    SimulationNoise,
    VirtualRobot,
    default_T_base_W,
    random_errors,
    simulate_session,
    workspace_configurations,
)
from multical.simulate.cpa import identify_cpa
from multical.simulate.methods import MethodNoise, default_T_base_tracker
from multical.simulate.selection import design_jacobian, greedy_d_optimal, multical_plan
from multical.validation import registered_errors

ROBOT = staubli_tx90()
ROD = Rod(125.0, 500.0, 90.0)
NOMINAL = ROD.tcp_mdh(ROBOT.mdh)
SIGMA1_MM = 0.01


def _three_dm(v: VirtualRobot, q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    T = default_T_base_tracker()
    p = apply_T(inv_T(T), v.ball_base_mm(q)) + rng.normal(0, SIGMA1_MM, (len(q), 3))
    mask = default_error_mask(NOMINAL).ravel()
    names = [n for n, m in zip(error_names(6), mask, strict=True) if m] + list(POSE_NAMES)
    out = solve(NOMINAL, mask, q, p, np.zeros(len(q), np.int64), names)
    m = NOMINAL.ravel().copy()
    m[mask] += out.errors
    return m.reshape(NOMINAL.shape)


def selection_experiment(robots: int = 15) -> dict[str, float]:
    res: dict[str, list[float]] = {
        k: [] for k in ("mc random", "mc d-opt", "3dm random", "3dm d-opt")
    }
    T, Tt = default_T_base_W(), default_T_base_tracker()
    for s in range(robots):
        rng = np.random.default_rng(s)
        v = VirtualRobot(ROBOT, ROD, random_errors(ROBOT, ROD, rng))
        qv = workspace_configurations(ROBOT, 100, rng, v.tcp_mdh)

        def score(mdh: np.ndarray, v: VirtualRobot = v, qv: np.ndarray = qv) -> float:
            return float(registered_errors(fk_tcp(mdh, qv), v.ball_base_mm(qv)).mean())

        noise = SimulationNoise(SIGMA1_MM, 0.0, 0.0)
        sess, _ = simulate_session(virtual=v, per_position=6, noise=noise, seed=rng)
        res["mc random"].append(score(calibrate(sess).tcp_mdh))
        q, pos = multical_plan(ROBOT, NOMINAL, PAPER_FIXTURE_W_MM, T, 30, rng)
        sess, _ = simulate_session(
            virtual=v, configurations_rad=q, position_index=pos, noise=noise, seed=rng
        )
        res["mc d-opt"].append(score(calibrate(sess).tcp_mdh))
        pool = workspace_configurations(ROBOT, 200, rng, NOMINAL)
        res["3dm random"].append(score(_three_dm(v, pool[:30], rng)))
        J = design_jacobian(NOMINAL, pool, fk_tcp(NOMINAL, pool) - Tt[:3, 3])
        res["3dm d-opt"].append(score(_three_dm(v, pool[greedy_d_optimal(J, 30)], rng)))
    return {k: float(np.mean(x)) for k, x in res.items()}


def cpa_experiment(robots: int = 10) -> dict[int, float]:
    out = {}
    for m in (5, 10, 20, 40):
        errs = []
        for s in range(robots):
            rng = np.random.default_rng(s)
            v = VirtualRobot(ROBOT, ROD, random_errors(ROBOT, ROD, rng))
            qv = workspace_configurations(ROBOT, 100, rng, v.tcp_mdh)
            res = identify_cpa(v, m, MethodNoise(SIGMA1_MM, 0.0), rng)
            errs.append(registered_errors(fk_tcp(res.tcp_mdh, qv), v.ball_base_mm(qv)).mean())
        out[m] = float(np.mean(errs))
    return out


def main() -> None:
    sel = selection_experiment()
    print("mean error (mm), sigma1 = 0.01 mm, 30 configurations, ideal robot:")
    for k, x in sel.items():
        print(f"  {k:11s} {x:.4f}")
    print(f"  MultiCal / 3DM: random {sel['mc random'] / sel['3dm random']:.2f}, "
          f"d-optimal {sel['mc d-opt'] / sel['3dm d-opt']:.2f}")  # fmt: skip
    print("CPA mean error (mm) against points per joint:")
    for m, x in cpa_experiment().items():
        print(f"  {m:3d} {x:.4f}")


if __name__ == "__main__":
    main()
