"""``multical.result/1``: CalibrationResult.save / multical.load_result round trip and predict's
input checks."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import multical
from multical.simulate import simulate_session

REPO_ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = REPO_ROOT / "tests" / "data" / "examples"
SESSION_FILE = EXAMPLES / "tx90-session.json"


@pytest.fixture(scope="module")
def example_result() -> multical.CalibrationResult:
    """The default identification of the shared example: full rank, no NaN."""
    return multical.calibrate(multical.load_session(SESSION_FILE))


@pytest.fixture(scope="module")
def diagnosis_result() -> multical.CalibrationResult:
    """All 5N errors on a simulated session: unidentifiable ones get NaN std errors and warnings."""
    session, _ = simulate_session(per_position=8, seed=0)
    result = multical.calibrate(session, parameters="all")
    assert np.isnan(result.std_errors).any()
    assert result.warnings
    return result


@pytest.fixture(scope="module")
def joints_deg() -> np.ndarray:
    rng = np.random.default_rng(7)
    return rng.uniform(-170.0, 170.0, size=(50, 6))


def _assert_same_result(
    a: multical.CalibrationResult, b: multical.CalibrationResult, q: Any
) -> None:
    np.testing.assert_allclose(a.predict(q), b.predict(q), rtol=0, atol=1e-9)
    assert a.names == b.names
    np.testing.assert_array_equal(np.isnan(a.std_errors), np.isnan(b.std_errors))
    np.testing.assert_allclose(a.std_errors, b.std_errors, rtol=1e-12, atol=0, equal_nan=True)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-15)
    assert a.warnings == b.warnings
    assert a.success == b.success
    assert a.rank == b.rank
    assert a.robot.model == b.robot.model
    np.testing.assert_allclose(a.robot.joint_limits_rad, b.robot.joint_limits_rad, atol=1e-12)
    np.testing.assert_allclose(a.T_base_W, b.T_base_W, rtol=0, atol=1e-12)


@pytest.mark.parametrize("which", ["example_result", "diagnosis_result"])
def test_save_load_round_trip(
    which: str, request: pytest.FixtureRequest, joints_deg: np.ndarray, tmp_path: Path
) -> None:
    result: multical.CalibrationResult = request.getfixturevalue(which)
    path = tmp_path / "result.json"
    result.save(path)
    loaded = multical.load_result(path)
    _assert_same_result(loaded, result, joints_deg)
    # ... and from the parsed document
    _assert_same_result(multical.load_result(json.loads(path.read_text())), result, joints_deg)


def test_loaded_result_can_be_saved_again(
    example_result: multical.CalibrationResult, joints_deg: np.ndarray, tmp_path: Path
) -> None:
    example_result.save(tmp_path / "first.json")
    loaded = multical.load_result(tmp_path / "first.json")
    loaded.save(tmp_path / "second.json")
    _assert_same_result(multical.load_result(tmp_path / "second.json"), example_result, joints_deg)


def test_saved_file_is_strict_json_with_nan_as_null(
    diagnosis_result: multical.CalibrationResult, tmp_path: Path
) -> None:
    path = tmp_path / "result.json"
    diagnosis_result.save(path)

    def refuse(token: str) -> None:
        raise AssertionError(f"non-standard JSON token {token}")

    doc = json.loads(path.read_text(), parse_constant=refuse)
    assert doc["format"] == "multical.result/1"
    k = len(diagnosis_result.names) - 6
    nan_errors = [
        n
        for n, se in zip(diagnosis_result.names[:k], diagnosis_result.std_errors[:k], strict=True)
        if np.isnan(se)
    ]
    assert nan_errors
    assert [e["name"] for e in doc["errors"] if e["std_error"] is None] == nan_errors
    assert doc["warnings"] == diagnosis_result.warnings


def test_predict_with_five_columns_names_joints_deg(
    example_result: multical.CalibrationResult, tmp_path: Path
) -> None:
    example_result.save(tmp_path / "r.json")
    for result in (example_result, multical.load_result(tmp_path / "r.json")):
        with pytest.raises(multical.InputError) as info:
            result.predict(np.zeros((4, 5)))
        assert info.value.field == "joints_deg"
        assert "5" in info.value.reason
        assert "6 joints" in info.value.reason


def test_predict_refuses_non_finite_joints(example_result: multical.CalibrationResult) -> None:
    q = np.zeros((3, 6))
    q[1, 2] = np.nan
    with pytest.raises(multical.InputError) as info:
        example_result.predict(q)
    assert info.value.field == "joints_deg"


def test_predict_accepts_a_single_configuration(example_result: multical.CalibrationResult) -> None:
    q = [10.0, -20.0, 30.0, 0.0, 45.0, 5.0]
    np.testing.assert_array_equal(example_result.predict(q), example_result.predict([q]))
    assert example_result.predict(q).shape == (1, 3)


def test_load_result_refuses_a_session(tmp_path: Path) -> None:
    with pytest.raises(multical.InputError) as info:
        multical.load_result(SESSION_FILE)
    assert info.value.field == "format"
    assert "multical.result/1" in info.value.reason


def test_load_result_missing_file(tmp_path: Path) -> None:
    with pytest.raises(multical.InputError) as info:
        multical.load_result(tmp_path / "gone.json")
    assert "gone.json" in str(info.value)


REQUIRED_KEYS = [
    "robot",
    "nominal",
    "rod",
    "T_base_W",
    "errors",
    "pose_std_errors",
    "correlation",
    "residuals",
    "observability",
    "rank",
    "solver",
]


@pytest.mark.parametrize("key", REQUIRED_KEYS)
def test_load_result_with_a_missing_section_is_an_input_error(
    example_result: multical.CalibrationResult, key: str
) -> None:
    doc = example_result.to_dict()
    del doc[key]
    with pytest.raises(multical.InputError) as info:
        multical.load_result(doc)
    assert key in str(info.value)
