"""DH import (standard and modified) and the presets: the Hayati model rebuilt on the joint
axes has the FK of the DH table it came from, at random joints, with the table's joint values;
robot files round-trip."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from multical.kinematics.transforms import make_T, rot_x, rot_z
from multical.measurement.errors import SessionError
from multical.measurement.session import load_session
from multical.robots.dh import DHError, robot_from_dh
from multical.robots.files import load_robot, read_robot, write_robot
from multical.robots.presets import _DH_PRESETS, PRESETS, preset
from multical.simulate.session import simulate_session


def _dh_fk(rows: Sequence[tuple[float, float, float, float]], q: np.ndarray, modified: bool):
    """Reference FK written from the textbook definitions, one config at a time."""
    out = []
    for qi in q:
        T = np.eye(4)
        for (c1, c2, c3, c4), qj in zip(rows, qi, strict=True):
            if modified:  # alpha_{i-1}, a_{i-1}, theta_i, d_i
                T = T @ make_T(rot_x(np.deg2rad(c1)), [c2, 0, 0])
                T = T @ make_T(rot_z(np.deg2rad(c3) + qj), [0, 0, c4])
            else:  # theta, d, a, alpha
                T = T @ make_T(rot_z(np.deg2rad(c1) + qj), [0, 0, c2])
                T = T @ make_T(rot_x(np.deg2rad(c4)), [c3, 0, 0])
        out.append(T)
    return np.array(out)


def _csv(header: str, rows) -> str:
    return header + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n"


@pytest.mark.parametrize("name", sorted(_DH_PRESETS))
def test_preset_fk_equals_its_dh_table(name: str) -> None:
    rows = _DH_PRESETS[name]["dh"]
    robot = preset(name)
    q = np.random.default_rng(3).uniform(-np.pi, np.pi, (500, 6))
    T_ref = _dh_fk(rows, q, modified=False)  # type: ignore[arg-type]
    T = robot.fk_flange(q)
    assert np.abs(T[:, :3, 3] - T_ref[:, :3, 3]).max() < 1e-9
    assert np.abs(T[:, :3, :3] - T_ref[:, :3, :3]).max() < 1e-12
    assert robot.speed_limits_rad_s is not None and robot.reach_mm is not None


def test_every_preset_has_limits_speeds_reach_and_a_source() -> None:
    assert len(PRESETS) >= 7
    for name in PRESETS:
        r = preset(name)
        assert r.n_joints == 6 and r.source and r.reach_mm and r.speed_limits_rad_s is not None


def test_modified_dh_csv_matches_craig_fk() -> None:
    rows = [
        (0, 0, 0, 400),
        (-90, 25, 0, 0),
        (0, 455, -90, 0),
        (-90, 35, 0, 420),
        (90, 0, 0, 0),
        (-90, 0, 180, 80),
    ]
    robot = robot_from_dh(_csv("alpha_deg,a_mm,theta_deg,d_mm", rows), "modified")
    q = np.random.default_rng(4).uniform(-3, 3, (300, 6))
    T = robot.fk_flange(q)
    T_ref = _dh_fk(rows, q, modified=True)
    assert np.abs(T - T_ref).max() < 1e-9


def test_standard_dh_csv_with_limits_and_speeds() -> None:
    text = _csv(
        "theta_deg,d_mm,a_mm,alpha_deg,lower_deg,upper_deg,speed_deg_s",
        [(0, 89.2, 0, 90, -170, 170, 180), (0, 0, -425, 0, -120, 120, 180)],
    )
    robot = robot_from_dh(text, "standard")
    np.testing.assert_allclose(np.rad2deg(robot.joint_limits_rad), [[-170, 170], [-120, 120]])
    np.testing.assert_allclose(np.rad2deg(robot.speed_limits_rad_s), [180, 180])  # type: ignore[arg-type]


def test_dh_errors_name_the_column() -> None:
    with pytest.raises(DHError, match="missing column"):
        robot_from_dh("theta_deg,d_mm\n0,1\n", "standard")
    with pytest.raises(DHError, match="row 1, a_mm: 'x' is not a number"):
        robot_from_dh("theta_deg,d_mm,a_mm,alpha_deg\n0,1,x,0\n", "standard")


def test_robot_file_round_trip_and_references(tmp_path: Path) -> None:
    r = preset("kr16")
    write_robot(tmp_path / "kr16.json", r)
    back = read_robot(tmp_path / "kr16.json")
    assert np.abs(back.mdh - r.mdh).max() < 1e-12
    np.testing.assert_allclose(back.speed_limits_rad_s, r.speed_limits_rad_s, rtol=1e-15)  # type: ignore[arg-type]
    assert load_robot("kr16.json", base_dir=tmp_path).model == "kuka_kr16"
    assert load_robot("ur5e").model == "ur5e"
    with pytest.raises(ValueError, match="neither a preset"):
        load_robot("nonesuch")


def test_session_names_a_robot_file(tmp_path: Path) -> None:
    doc = simulate_session(seed=1)[0].to_dict()
    write_robot(tmp_path / "tx90.json", preset("tx90"))
    doc["robot"] = {"file": "tx90.json"}
    (tmp_path / "s.json").write_text(json.dumps(doc))
    session = load_session(tmp_path / "s.json")
    np.testing.assert_allclose(session.robot.mdh, preset("tx90").mdh, atol=1e-12)
    doc["robot"] = {"file": "missing.json"}
    with pytest.raises(SessionError, match=r"robot\.file: .*neither a preset"):
        load_session(doc)
