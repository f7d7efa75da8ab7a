"""``multical simulate-demo``: simulated TX90 cells calibrated and validated offline; a table."""

from __future__ import annotations

import time

import numpy as np

from multical.cli import render
from multical.identify.calibrate import calibrate
from multical.kinematics.mdh import fk_tcp
from multical.simulate import SimulationNoise, simulate_session, simulate_validation
from multical.validation import AccuracyStats, registered_errors


def run_demo(seeds: int = 20, per_position: int = 8) -> int:
    c = render.console()
    c.print(
        f"[bold]MultiCal demo[/]: {seeds} simulated Staubli TX90 cells with random MDH errors, "
        f"rod 125-500-90, {per_position} readings at each of the 5 fixture positions, sensor "
        "noise 3 um, mounting repeatability 17 um; validation: 100 whole-workspace "
        "configurations measured with 43 um noise, rigidly registered (paper Section 5)."
    )
    before, after = [], []
    solve_s = 0.0
    noise = SimulationNoise(sensor_mm=0.003, encoder_rad=float(np.deg2rad(0.0005)), datum_mm=0.017)
    with render.progress() as progress:
        task = progress.add_task("simulate, calibrate, validate", total=seeds)
        for seed in range(seeds):
            session, truth = simulate_session(per_position=per_position, noise=noise, seed=seed)
            t0 = time.perf_counter()
            result = calibrate(session)
            solve_s += time.perf_counter() - t0
            q, measured = simulate_validation(truth, session.robot, 100, seed=1000 + seed)
            before.append(registered_errors(fk_tcp(session.tcp_mdh, q), measured))
            after.append(registered_errors(fk_tcp(result.tcp_mdh, q), measured))
            progress.advance(task)
    render.accuracy_table(
        {
            "before (nominal)": AccuracyStats.from_errors(np.concatenate(before)),
            "after (calibrated)": AccuracyStats.from_errors(np.concatenate(after)),
        },
        title=f"TCP position error over {seeds} cells x 100 validation configurations (mm)",
    )
    c.print(f"mean identification time {solve_s / seeds * 1000:.2f} ms per session")
    return 0
