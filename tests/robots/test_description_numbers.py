"""Numbers of robot files and DH tables: NaN, infinities and absurd magnitudes are refused
naming the field and the joint (a RobotFileError / DHError), never built into a Robot that
the service would store (SQLite kept NaN, PostgreSQL's JSON refused it) or plan with."""

from __future__ import annotations

import math
import re
from typing import Any

import pytest

from multical.robots.dh import DHError, robot_from_dh
from multical.robots.errors import RobotFileError
from multical.robots.files import robot_from_dict, robot_to_dict
from multical.robots.presets import preset

NAN, INF = math.nan, math.inf


def _with(path: str, value: Any) -> dict[str, Any]:
    doc: Any = robot_to_dict(preset("ur5e"))
    *parents, last = path.split(".")
    node = doc
    for key in parents:
        node = node[int(key)] if isinstance(node, list) else node[key]
    node[int(last) if isinstance(node, list) else last] = value
    return dict(doc)


@pytest.mark.parametrize(
    ("path", "value", "field", "words"),
    [
        ("joint_limits_deg.2.0", NAN, "joint_limits_deg[2]", "joint 3: the lower limit is nan"),
        ("joint_limits_deg.0.1", INF, "joint_limits_deg[0]", "joint 1: the upper limit is inf"),
        ("joint_limits_deg.3.0", -1e308, "joint_limits_deg[3]", "within +-3600 (ten turns)"),
        ("joint_limits_deg.4.0", 400.0, "joint_limits_deg[4]", "joint 5: the lower limit 400"),
        ("speed_limits_deg_s.1", NAN, "speed_limits_deg_s[1]", "joint 2: the top speed is nan"),
        ("speed_limits_deg_s.2", 1e308, "speed_limits_deg_s[2]", "up to 36000"),
        ("speed_limits_deg_s.3", -1.0, "speed_limits_deg_s[3]", "give a positive number"),
        ("mdh.2.a_mm", INF, "mdh[2].a_mm", "joint 3: a_mm is inf; give a finite number of mm"),
        ("mdh.3.theta_deg", NAN, "mdh[3].theta_deg", "joint 4: theta_deg is nan"),
        ("mdh.4.d_mm", 1e308, "mdh[4].d_mm", "within +-1e+06"),
        ("mdh.0.beta_deg", "x", "mdh[0].beta_deg", "is missing or not a number"),
        ("reach_mm", INF, "reach_mm", "give the arm's reach in mm"),
        ("link_lengths_mm.1", NAN, "link_lengths_mm[1]", "is nan; give a finite length in mm"),
        ("capsule_radii_mm.0", INF, "capsule_radii_mm", "expected 4 positive radii in mm"),
    ],
)
def test_a_robot_files_bad_number_names_field_and_joint(
    path: str, value: Any, field: str, words: str
) -> None:
    with pytest.raises(RobotFileError) as caught:
        robot_from_dict(_with(path, value))
    assert caught.value.field == field, caught.value
    assert words in caught.value.reason, caught.value


def test_a_frame_of_nan_or_1e308_names_it() -> None:
    for bad in (NAN, 1e308):
        T = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, bad], [0.0, 0.0, 1.0, 0.0], [0, 0, 0, 1.0]]
        doc = {**robot_to_dict(preset("ur5e")), "T_frameN_flange_mm": T}
        with pytest.raises(RobotFileError) as caught:
            robot_from_dict(doc)
        assert caught.value.field == "T_frameN_flange_mm"


@pytest.mark.parametrize(
    ("column", "value", "words"),
    [
        ("d_mm", "nan", "row 2 (joint 2), d_mm: 'nan'; give a finite number within +-1e+06"),
        ("a_mm", "inf", "row 2 (joint 2), a_mm: 'inf'"),
        ("alpha_deg", "1e308", "row 2 (joint 2), alpha_deg: '1e308'; give a finite number"),
        ("speed_deg_s", "-inf", "row 2 (joint 2), speed_deg_s: '-inf'"),
    ],
)
def test_a_dh_tables_bad_number_names_row_and_column(column: str, value: str, words: str) -> None:
    header = "theta_deg,d_mm,a_mm,alpha_deg,speed_deg_s"
    rows = [["0", "400", "180", "-90", "100"], ["-90", "0", "600", "0", "100"]]
    rows[1][header.split(",").index(column)] = value
    text = header + "\n" + "\n".join(",".join(r) for r in rows) + "\n"
    with pytest.raises(DHError, match=re.escape(words)):
        robot_from_dh(text, "standard")


def test_a_valid_file_and_table_still_load() -> None:
    doc = robot_to_dict(preset("ur5e"))
    assert robot_from_dict(doc).n_joints == 6
    text = "theta_deg,d_mm,a_mm,alpha_deg\n0,400,180,-90\n-90,0,600,0\n"
    assert robot_from_dh(text, "standard").n_joints == 2
