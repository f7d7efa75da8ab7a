"""The ``multical`` command line, run as a real subprocess.

The end-to-end path (calibrate -> predict -> rigid-registration score) runs on the independent
simulator's example data; a table of bad inputs checks the CLI's contract for user errors:
exit code 2, one ``multical: error: ...`` line naming the field or file, never a traceback.
Subprocesses dominate the runtime, so the good path runs once per module.
"""

from __future__ import annotations

import copy
import csv
import json
import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import multical
from multical.kinematics.transforms import apply_T, kabsch

REPO_ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = REPO_ROOT / "tests" / "data" / "examples"
SESSION_FILE = EXAMPLES / "tx90-session.json"
VALIDATION_FILE = EXAMPLES / "tx90-validation.csv"
JOINT_COLUMNS = [f"j{i}_deg" for i in range(1, 7)]

_SCRIPT = Path(sys.executable).with_name("multical")
# The installed console script when it sits next to this interpreter, else the module.
MULTICAL = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "multical.cli"]


def run(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "COLUMNS": "120", "NO_COLOR": "1", "PYTHONIOENCODING": "utf-8"}
    return subprocess.run(
        [*MULTICAL, *map(str, args)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        encoding="utf-8",
        timeout=120,
        check=False,
    )


def read_validation() -> tuple[np.ndarray, np.ndarray]:
    with open(VALIDATION_FILE, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == [*JOINT_COLUMNS, "x_mm", "y_mm", "z_mm"]
    data = np.array(rows[1:], dtype=float)
    return data[:, :6], data[:, 6:]


def write_joints_csv(path: Path, header: list[str], rows: list[list[Any]]) -> Path:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return path


def table_row(stdout: str, label: str) -> list[float]:
    """The numbers in the rich-table row starting with ``label``."""
    for line in stdout.splitlines():
        cells = [c.strip() for c in re.split(r"[│|┃]", line) if c.strip()]
        if cells and cells[0] == label:
            return [float(c) for c in cells[1:]]
    raise AssertionError(f"no {label!r} row in:\n{stdout}")


# --- the good path -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """calibrate the shared example, then predict the validation joints (two subprocesses)."""
    work = tmp_path_factory.mktemp("cli")
    q, _ = read_validation()
    joints = write_joints_csv(work / "JOINTS.csv", JOINT_COLUMNS, q.tolist())
    cal = run("calibrate", SESSION_FILE, "-o", "RESULT.json", cwd=work)
    pred = run("predict", "RESULT.json", joints, "-o", "POSITIONS.csv", cwd=work)
    return {"work": work, "calibrate": cal, "predict": pred}


def test_calibrate_writes_a_result(pipeline: dict[str, Any]) -> None:
    cal = pipeline["calibrate"]
    assert cal.returncode == 0, cal.stderr
    assert "Traceback" not in cal.stdout + cal.stderr
    assert "da1" in cal.stdout  # the summary table of identified errors
    assert "RESULT.json" in cal.stdout
    path = pipeline["work"] / "RESULT.json"
    assert path.is_file()
    doc = json.loads(path.read_text())
    assert doc["format"] == "multical.result/1"
    assert doc["solver"]["success"] is True
    # the file is the library's own: it loads back
    assert multical.load_result(path).robot.n_joints == 6


def test_predict_writes_positions(pipeline: dict[str, Any]) -> None:
    pred = pipeline["predict"]
    assert pred.returncode == 0, pred.stderr
    assert "Traceback" not in pred.stdout + pred.stderr
    with open(pipeline["work"] / "POSITIONS.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["x_mm", "y_mm", "z_mm"]
    assert len(rows) == 1 + 100
    xyz = np.array(rows[1:], dtype=float)
    assert xyz.shape == (100, 3)
    assert np.all(np.isfinite(xyz))


def test_predictions_meet_the_paper_accuracy(pipeline: dict[str, Any]) -> None:
    """Rigid best-fit registration onto the measured points, then the distance errors."""
    assert pipeline["predict"].returncode == 0, pipeline["predict"].stderr
    with open(pipeline["work"] / "POSITIONS.csv", newline="") as fh:
        predicted = np.array(list(csv.reader(fh))[1:], dtype=float)
    _, measured = read_validation()
    T = kabsch(predicted, measured)
    err = np.linalg.norm(apply_T(T, predicted) - measured, axis=1)
    # docs/usage.md: textbook least_squares gives 0.216 mean / 0.395 max; nominal 3.52 / 8.22
    assert err.mean() < 0.25, err.mean()
    assert err.max() < 0.45, err.max()


def test_score_result_and_nominal(pipeline: dict[str, Any]) -> None:
    work = pipeline["work"]
    assert pipeline["calibrate"].returncode == 0
    cal = run("score", "RESULT.json", VALIDATION_FILE, cwd=work)
    assert cal.returncode == 0, cal.stderr
    mean, mx, *_ = table_row(cal.stdout, "calibrated")
    assert mean < 0.25
    assert mx < 0.45
    nom = run("score", SESSION_FILE, VALIDATION_FILE, cwd=work)
    assert nom.returncode == 0, nom.stderr
    mean, mx, *_ = table_row(nom.stdout, "nominal")
    assert mean == pytest.approx(3.52, abs=0.02)
    assert mx == pytest.approx(8.22, abs=0.02)


def test_demo_prints_before_and_after(tmp_path: Path) -> None:
    out = run("simulate-demo", "--seeds", "2", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stdout + out.stderr
    before = table_row(out.stdout, "before (nominal)")
    after = table_row(out.stdout, "after (calibrated)")
    assert before[-1] == after[-1] == 200  # 2 cells x 100 validation configurations
    assert after[0] < before[0]  # calibration improves the mean error


# --- bad input -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory with a good session, a good result (made in-process) and a JOINTS.csv."""
    work = tmp_path_factory.mktemp("bad-input")
    doc = json.loads(SESSION_FILE.read_text())
    (work / "session.json").write_text(json.dumps(doc))
    multical.calibrate(multical.load_session(doc)).save(work / "result.json")
    q, _ = read_validation()
    write_joints_csv(work / "joints.csv", JOINT_COLUMNS, q[:5].tolist())
    return work


def _session_with(work: Path, name: str, mutate: Callable[[dict[str, Any]], None]) -> str:
    doc = json.loads((work / "session.json").read_text())
    mutate(doc)
    (work / name).write_text(json.dumps(doc))  # NaN is written as the NaN token
    return name


def _result_with(work: Path, name: str, mutate: Callable[[dict[str, Any]], None]) -> str:
    doc = copy.deepcopy(json.loads((work / "result.json").read_text()))
    mutate(doc)
    (work / name).write_text(json.dumps(doc))
    return name


def case_missing_session(w: Path) -> list[str]:
    return ["calibrate", "no-such-session.json"]


def case_invalid_json(w: Path) -> list[str]:
    (w / "broken.json").write_text('{"format": "multical.session/1", "robot": ')
    return ["calibrate", "broken.json"]


def case_nan_joint(w: Path) -> list[str]:
    def mutate(d: dict[str, Any]) -> None:
        d["measurements"][3]["joints_deg"][1] = float("nan")

    return ["calibrate", _session_with(w, "nan-joint.json", mutate)]


def case_displacement_20mm(w: Path) -> list[str]:
    def mutate(d: dict[str, Any]) -> None:
        d["measurements"][5]["displacement_mm"] = [0.0, 20.0, 0.0]

    return ["calibrate", _session_with(w, "far.json", mutate)]


def case_joints_wrong_header(w: Path) -> list[str]:
    write_joints_csv(w / "badheader.csv", ["a1", "a2", "a3", "a4", "a5", "a6"], [[0] * 6])
    return ["predict", "result.json", "badheader.csv", "-o", "out.csv"]


def case_joints_not_a_number(w: Path) -> list[str]:
    write_joints_csv(w / "nonnumber.csv", JOINT_COLUMNS, [[0] * 6, [1, 2, "abc", 4, 5, 6]])
    return ["predict", "result.json", "nonnumber.csv", "-o", "out.csv"]


def case_joints_five_columns(w: Path) -> list[str]:
    write_joints_csv(w / "five.csv", JOINT_COLUMNS[:5], [[0] * 5])
    return ["predict", "result.json", "five.csv", "-o", "out.csv"]


def case_result_is_a_session(w: Path) -> list[str]:
    return ["predict", "session.json", "joints.csv", "-o", "out.csv"]


def case_result_without_pose(w: Path) -> list[str]:
    def mutate(d: dict[str, Any]) -> None:
        del d["T_base_W"]

    return ["predict", _result_with(w, "nopose.json", mutate), "joints.csv", "-o", "out.csv"]


def case_score_truncated_result(w: Path) -> list[str]:
    def mutate(d: dict[str, Any]) -> None:
        del d["solver"]

    return ["score", _result_with(w, "nosolver.json", mutate), str(VALIDATION_FILE)]


# (builder of argv in the work directory, fragments the error line must contain)
BAD_INPUT = [
    pytest.param(case_missing_session, ["no-such-session.json"], id="missing-file"),
    pytest.param(case_invalid_json, ["broken.json", "JSON"], id="invalid-json"),
    pytest.param(case_nan_joint, ["measurements[3].joints_deg[1]"], id="nan-joint"),
    pytest.param(
        case_displacement_20mm, ["measurements[5].displacement_mm", "15"], id="displacement-20mm"
    ),
    pytest.param(case_joints_wrong_header, ["badheader.csv", "j1_deg"], id="joints-wrong-header"),
    pytest.param(
        case_joints_not_a_number, ["nonnumber.csv", "j3_deg", "abc"], id="joints-not-a-number"
    ),
    pytest.param(case_joints_five_columns, ["five.csv", "6 joints"], id="joints-five-columns"),
    pytest.param(
        case_result_is_a_session, ["format", "multical.result/1"], id="result-is-a-session"
    ),
    pytest.param(case_result_without_pose, ["T_base_W"], id="result-without-pose"),
    pytest.param(case_score_truncated_result, ["solver"], id="score-truncated-result"),
]


@pytest.mark.parametrize(("build", "fragments"), BAD_INPUT)
def test_bad_input_is_one_error_line(
    files: Path, build: Callable[[Path], list[str]], fragments: list[str]
) -> None:
    out = run(*build(files), cwd=files)
    assert "Traceback" not in out.stdout + out.stderr, out.stderr
    assert out.returncode == 2, (out.returncode, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith("multical: error:"), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
