"""Export: the URDF's kinematics, loaded by an independent library (yourdfpy), equals ours;
the JSON / YAML parameter sets round-trip the calibrated model; the CLI writes all three."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import multical
from multical.export import parameter_set, urdf_string
from multical.export.urdf import rpy_from_R
from multical.kinematics.mdh import fk_pose, mdh_from_rows
from multical.kinematics.transforms import from_rpy_rad
from multical.robots import Rod, staubli_tx90
from multical.simulate.session import simulate_session

yourdfpy = pytest.importorskip("yourdfpy", reason="yourdfpy is in the dev extra")


@pytest.fixture(scope="module")
def result() -> multical.CalibrationResult:
    session, _ = simulate_session(seed=3, per_position=6)
    return multical.calibrate(session, parameters="all")


def _random_table(rng: np.random.Generator) -> np.ndarray:
    """A TX90 flange table with mm / 0.5 deg errors on every parameter, beta included."""
    m = staubli_tx90().mdh.copy()
    m[:, [1, 2]] += rng.normal(0, 1.0, (6, 2))
    m[:, [0, 3, 4]] += rng.normal(0, np.deg2rad(0.5), (6, 3))
    return m


def _urdf_fk(text: str, tmp_path: Path, q: np.ndarray, frame: str) -> np.ndarray:
    path = tmp_path / "robot.urdf"
    path.write_text(text)
    model = yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=True)
    names = [f"joint_{i + 1}" for i in range(q.shape[1])]
    out = []
    for qi in q:
        model.update_cfg(dict(zip(names, qi, strict=True)))
        out.append(model.get_transform(frame, "base_link"))
    T = np.array(out)
    T[:, :3, 3] *= 1000.0  # m -> mm
    return T


def test_urdf_fk_equals_ours_with_beta(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    flange = _random_table(rng)
    flange[1, 4] = np.deg2rad(0.7)  # beta_2 clearly nonzero (the TX90's parallel pair)
    rod = Rod(125.0, 500.0, 90.0)
    tcp = rod.tcp_mdh(flange)
    q = rng.uniform(-np.pi, np.pi, (25, 6))
    text = urdf_string(flange, tcp, staubli_tx90().joint_limits_rad)
    for frame, table in (("flange", flange), ("tcp", tcp)):
        ours = fk_pose(table, q)
        theirs = _urdf_fk(text, tmp_path, q, frame)
        assert np.max(np.abs(theirs[:, :3, 3] - ours[:, :3, 3])) < 1e-9  # mm
        assert np.max(np.abs(theirs[:, :3, :3] - ours[:, :3, :3])) < 1e-12


def test_urdf_fk_equals_calibrated_result(
    tmp_path: Path, result: multical.CalibrationResult
) -> None:
    q = np.random.default_rng(1).uniform(-np.pi, np.pi, (10, 6))
    text = urdf_string(result.robot.mdh, result.tcp_mdh, result.robot.joint_limits_rad)
    theirs = _urdf_fk(text, tmp_path, q, "tcp")
    assert np.max(np.abs(theirs[:, :3, 3] - result.predict(np.rad2deg(q)))) < 1e-9


def test_rpy_round_trip_including_gimbal_lock() -> None:
    rng = np.random.default_rng(2)
    rpys = [rng.uniform(-np.pi, np.pi, 3) for _ in range(50)]
    rpys += [np.array([0.3, np.pi / 2, -1.1]), np.array([0.3, -np.pi / 2, 0.4])]
    for rpy in rpys:
        R = from_rpy_rad(rpy)
        assert np.allclose(from_rpy_rad(rpy_from_R(R)), R, atol=1e-12)


@pytest.mark.parametrize("off_lock", [1e-3, 1e-6, 1e-8, 1e-10, 1e-12, 1e-14])
@pytest.mark.parametrize("side", [1.0, -1.0])
def test_rpy_rebuilds_the_rotation_near_gimbal_lock(off_lock: float, side: float) -> None:
    """cos(pitch) of 1e-10 lost 1.5e-6 rad when roll and yaw were each taken from two entries
    of that size (a generated URDF chain's export -> import round trip)."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        roll, yaw = rng.uniform(-np.pi, np.pi, 2)
        R = from_rpy_rad([roll, side * (np.pi / 2 - off_lock), yaw])
        assert np.abs(from_rpy_rad(rpy_from_R(R)) - R).max() < 1e-14


def test_parameter_set_reproduces_the_model(result: multical.CalibrationResult) -> None:
    doc = parameter_set(result)
    assert doc["format"] == "multical.parameters/1"
    assert np.allclose(mdh_from_rows(doc["robot"]["mdh"]), result.robot.mdh, atol=1e-12)
    assert np.allclose(mdh_from_rows(doc["robot"]["tcp_mdh"]), result.tcp_mdh, atol=1e-12)
    assert yaml.safe_load(yaml.safe_dump(doc)) == json.loads(json.dumps(doc))


def test_cli_export_all_formats(tmp_path: Path, result: multical.CalibrationResult) -> None:
    result.save(tmp_path / "r.json")
    for fmt in ("json", "yaml", "urdf"):
        out = tmp_path / f"model.{fmt}"
        cmd = [sys.executable, "-m", "multical.cli", "export", str(tmp_path / "r.json")]
        p = subprocess.run(
            [*cmd, "--format", fmt, "-o", str(out)], capture_output=True, text=True, check=False
        )
        assert p.returncode == 0, p.stderr
        assert out.stat().st_size > 500
    loaded = yaml.safe_load((tmp_path / "model.yaml").read_text())
    assert np.allclose(mdh_from_rows(loaded["robot"]["mdh"]), result.robot.mdh, atol=1e-12)
    q = np.zeros((1, 6))
    theirs = _urdf_fk((tmp_path / "model.urdf").read_text(), tmp_path, q, "tcp")
    assert np.max(np.abs(theirs[0, :3, 3] - result.predict(q)[0])) < 1e-9
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "multical.cli",
            "export",
            str(tmp_path / "nope.json"),
            "--format",
            "urdf",
            "-o",
            str(tmp_path / "x.urdf"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1, bad.stderr
