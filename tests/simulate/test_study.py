"""The studies: reproducible, paired, the validation protocol, and the CLI end to end."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from multical.simulate.study import (
    TrialSpec,
    compare_specs,
    positions_specs,
    rods_specs,
    run_trial,
    run_trials,
    summarise,
)

_SCRIPT = Path(sys.executable).with_name("multical")
MULTICAL = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "multical.cli"]


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "COLUMNS": "140", "NO_COLOR": "1"}
    return subprocess.run(
        [*MULTICAL, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )


def test_same_seed_gives_identical_tables_serial_or_in_a_pool():
    specs = compare_specs(2, seed=5, sigma1_levels_mm=(0.01,), sigma2_levels_deg=(), counts=())
    a = summarise(run_trials(specs, workers=1))
    b = summarise(run_trials(specs, workers=2))
    assert a == b
    other = summarise(run_trials([replace(s, seed=6) for s in specs], workers=1))
    assert [r["mean_mm"] for r in other] != [r["mean_mm"] for r in a]


def test_methods_of_a_trial_see_the_same_robot_and_validation():
    base = TrialSpec("t", "s", "3dm", sigma1_mm=0.0, trial=3, seed=1)
    # Noise-free 3DM and 6DM on the same ideal robot both recover it: equal, ~zero errors.
    assert run_trial(base)["mean_mm"] < 1e-8
    assert run_trial(replace(base, method="6dm", stream=7))["mean_mm"] < 1e-8


def test_validation_protocol_is_the_papers():
    """100 whole-workspace configurations, 43 um scanner, rigid registration: a perfect model
    scores the scanner's noise (mean of a 3D Gaussian's length, 1.6 x 43 um after fitting)."""
    spec = TrialSpec("t", "s", "3dm", sigma1_mm=0.0, realism="paper", rod_sag=False)
    row = run_trial(replace(spec, validation_noise_mm=0.043))
    for key in ("mean_mm", "max_mm", "median_mm", "std_mm"):
        assert np.isfinite(row[key])
    # 3DM cannot absorb compliance, so the score is compliance plus the scanner floor.
    assert 0.05 < row["mean_mm"] < 0.5
    ideal = run_trial(replace(spec, realism="ideal", validation_noise_mm=0.043))
    assert ideal["mean_mm"] == pytest.approx(0.043 * np.sqrt(8 / np.pi), rel=0.2)


def test_study_specs_cover_the_papers_comparisons():
    specs = compare_specs(1, 0)
    studies = {s.study for s in specs}
    assert studies == {"sigma1", "sigma2", "configurations", "table4"}
    assert {s.method for s in specs} == {"multical", "3dm", "6dm", "1dm", "cpa"}
    rods = rods_specs(1, 0)
    assert len(rods) == 30 and {s.rod_sag for s in rods} == {False, True}
    assert [s.positions for s in positions_specs(1, 0)] == [1, 2, 3, 4, 5] * 2


def test_rod_sag_hurts_a_long_rod_more_than_a_short_one():
    def err(rod: tuple[float, float, float], sag: bool) -> float:
        spec = TrialSpec(
            "t", "s", "multical", rod=rod, realism="paper", rod_sag=sag, sigma1_mm=0.003,
            validation_noise_mm=0.0,
        )  # fmt: skip
        return float(np.mean([run_trial(replace(spec, trial=t))["mean_mm"] for t in range(4)]))

    short = err((125.0, 200.0, 90.0), True) - err((125.0, 200.0, 90.0), False)
    long = err((425.0, 650.0, 90.0), True) - err((425.0, 650.0, 90.0), False)
    assert long > short + 0.01


def test_cli_quick_study_writes_csv_and_png(tmp_path: Path):
    out = tmp_path / "out"
    r = _cli("simulate", "compare", "--quick", "--trials", "1", "-o", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for name in ("compare-trials.csv", "compare-summary.csv", "fig-s3.png", "table4.png"):
        assert (out / name).stat().st_size > 100, name
    with open(out / "compare-summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["method"] for r in rows} == {"multical", "3dm", "6dm", "1dm", "cpa"}
    assert (out / "fig-s3.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_rejects_bad_study_input_with_one_line(tmp_path: Path):
    r = _cli("simulate", "positions", "--trials", "0", cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["multical: error: --trials: is 0; give at least 1"]
    r = _cli("simulate", cwd=tmp_path)
    assert r.returncode == 2 and "-o/--output" in r.stderr and "Traceback" not in r.stderr


def test_cli_session_still_written(tmp_path: Path):
    r = _cli("simulate", "-o", "s.json", "--realistic", "--per-position", "3", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    import multical

    session = multical.load_session(tmp_path / "s.json")
    assert session.n_readings == 15
    assert np.abs(session.displacement_mm).max() <= 0.02  # aligned in closed loop


def test_a_setting_draws_the_same_numbers_whatever_runs_beside_it():
    def multical_rows(methods: tuple[str, ...], factor: int) -> list[float]:
        specs = compare_specs(
            2, 0, (0.01,), (), (), methods=methods, one_dm_factor=factor
        )  # fmt: skip
        rows = run_trials([s for s in specs if s.method == "multical"])
        return [r["mean_mm"] for r in rows]

    assert multical_rows(("multical", "1dm"), 1) == multical_rows(("multical", "3dm"), 3)
