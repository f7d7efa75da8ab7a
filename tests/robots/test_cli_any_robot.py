"""`multical simulate --robot`, `calibrate` and `score` on a robot other than the TX90: the
session simulates, calibrates to the validation accuracy of the TX90's, and the summary names
the errors left out and what each equals."""

from __future__ import annotations

from pathlib import Path

import pytest

from multical.cli.main import main


def test_simulate_calibrate_score_a_kr16(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    s, v, r = tmp_path / "s.json", tmp_path / "v.csv", tmp_path / "r.json"
    assert main(["simulate", "--robot", "kr16", "-o", str(s), "--validation", str(v)]) == 0
    assert main(["calibrate", str(s), "-o", str(r)]) == 0
    out = capsys.readouterr().out
    assert "rank 27/27" in out
    assert "left out (not identifiable from the structure): dtheta1" in " ".join(out.split())
    assert main(["score", str(r), str(v)]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines() if "calibrated" in line)
    mean_mm = float(row.split("│")[2])
    assert mean_mm < 0.2  # the TX90's is ~0.07 mm with the same default noise


def test_realistic_is_refused_for_other_robots(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["simulate", "--robot", "ur5e", "--realistic", "-o", str(tmp_path / "s.json")]
    assert main(argv) == 2
    assert "--realistic" in capsys.readouterr().err
