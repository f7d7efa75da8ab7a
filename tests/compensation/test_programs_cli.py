"""``multical compensate RESULT.json --program PROG -o OUT`` end to end (a real process)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

import multical
from multical.compensation import compensate_program
from tests.compensation import programs_support as ps

RUN = [sys.executable, "-m", "multical.cli", "compensate"]


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*RUN, *argv], capture_output=True, text=True, check=False)


def _result_file(
    tmp_path: Path, result: multical.CalibrationResult
) -> tuple[Path, multical.CalibrationResult]:
    path = tmp_path / "result.json"
    path.write_text(json.dumps(result.to_dict()))
    return path, multical.load_result(path)


def test_cli_writes_the_compensated_program(
    tmp_path: Path, kuka: multical.CalibrationResult
) -> None:
    r, result = _result_file(tmp_path, kuka)
    text, _ = ps.krl_program(result)
    prog = tmp_path / "seam.dat"
    prog.write_bytes(text.replace("\n", "\r\n").encode())  # controller files: CRLF kept
    out = tmp_path / "seam_comp.dat"
    p = _run(str(r), "--program", str(prog), "-o", str(out))
    assert p.returncode == 0, p.stderr
    expected = compensate_program(prog.read_bytes().decode(), "krl", result, result.nominal)
    assert out.read_bytes().decode() == expected.text
    assert out.read_bytes().count(b"\r\n") == text.count("\n")
    assert "4 targets" in p.stdout and "XP2" in p.stdout and "predicted residual max" in p.stdout


def test_cli_format_flag_and_refusals(tmp_path: Path, ur: multical.CalibrationResult) -> None:
    r, result = _result_file(tmp_path, ur)
    text, _ = ps.ur_program(result)
    prog = tmp_path / "seam.txt"
    prog.write_text(text)
    out = tmp_path / "out.txt"
    p = _run(str(r), "--program", str(prog), "-o", str(out))
    assert p.returncode == 2 and "give --format rapid|krl|urscript" in p.stderr
    p = _run(str(r), "--program", str(prog), "--format", "urscript", "-o", str(out))
    assert p.returncode == 0, p.stderr
    assert out.read_text() == compensate_program(text, "urscript", result, result.nominal).text
    prog.write_text(text.replace("movel(seam,", "movel(pose_trans(seam, p[0,0,0,0,0,0]),"))
    p = _run(str(r), "--program", str(prog), "--format", "urscript", "-o", str(out))
    assert p.returncode == 2
    assert f"{prog}: line 11, column 9: movel target 'pose_trans(" in p.stderr


@pytest.mark.parametrize("extra", [[], ["t.csv", "--program", "p.mod"]])
def test_cli_needs_exactly_one_input(tmp_path: Path, extra: list[str]) -> None:
    p = _run("r.json", *extra, "-o", str(tmp_path / "o"))
    assert p.returncode == 2 and "either TARGETS.csv or --program" in p.stderr


def test_cli_joint_targets_option(tmp_path: Path, abb: multical.CalibrationResult) -> None:
    r, result = _result_file(tmp_path, abb)
    text = ps.rapid_joint_program(result)
    prog = tmp_path / "seam.mod"
    prog.write_text(text)
    for argv, mode in (([], "as-taught"), (["--joint-targets", "nominal"], "nominal")):
        out = tmp_path / f"{mode}.mod"
        p = _run(str(r), "--program", str(prog), *argv, "-o", str(out))
        assert p.returncode == 0, p.stderr
        expected = compensate_program(text, "rapid", result, result.nominal, joint_targets=mode)  # type: ignore[arg-type]
        assert out.read_text() == expected.text
    assert (tmp_path / "as-taught.mod").read_text() != (tmp_path / "nominal.mod").read_text()
    assert "jWeld" in p.stdout and "9 targets" in p.stdout, p.stdout
    p = _run(str(r), "--program", str(prog), "--joint-targets", "computed", "-o", "x.mod")
    assert p.returncode == 2 and "invalid choice: 'computed'" in p.stderr
    p = _run(str(r), "t.csv", "--joint-targets", "nominal", "-o", str(tmp_path / "o.csv"))
    assert p.returncode == 2 and "apply to --program only" in p.stderr
    prog.write_text(text.replace("[[-20.0,30.0,", "[[-20.0,170.0,", 1))
    p = _run(str(r), "--program", str(prog), "--joint-targets", "nominal", "-o", "x.mod")
    assert p.returncode == 2
    assert f"{prog}: line 11, column 40: joint target jWeld: joint 2 = 170.0 deg" in p.stderr


def test_cli_max_joint_change_option(
    tmp_path: Path, kuka: multical.CalibrationResult, monkeypatch: pytest.MonkeyPatch
) -> None:
    r, result = _result_file(tmp_path, kuka)
    monkeypatch.setitem(ps.KRL_POINTS, "XP1", ([20, -80, 100, 30, 0.3, 50], 1, 3, "int"))
    text, _ = ps.krl_program(result)
    prog = tmp_path / "seam.dat"
    prog.write_text(text)
    out = tmp_path / "out.dat"
    p = _run(str(r), "--program", str(prog), "-o", str(out))
    assert p.returncode == 2 and not out.exists()
    assert f"{prog}: line 11, column 12: target XP1: compensated, joint 4 turns" in p.stderr
    p = _run(str(r), "--program", str(prog), "--max-joint-change-deg", "16", "-o", str(out))
    assert p.returncode == 0, p.stderr
    expected = compensate_program(text, "krl", result, result.nominal, max_joint_change_deg=16)
    assert out.read_text() == expected.text
    assert "joint_change_deg" in p.stdout and "15.785" in p.stdout, p.stdout
    p = _run(str(r), "t.csv", "--max-joint-change-deg", "16", "-o", str(tmp_path / "o.csv"))
    assert p.returncode == 2 and "applies to --program only" in p.stderr
