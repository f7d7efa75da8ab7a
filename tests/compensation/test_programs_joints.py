"""Joint targets of controller programs: left as taught (the default), or read as the nominal
model's and compensated (``joint_targets="nominal"``), in the three formats."""

from __future__ import annotations

import re
from collections.abc import Callable

import numpy as np
import pytest

import multical
from multical.compensation import compensate_program
from multical.compensation.programs import parse_joint_targets
from multical.kinematics.mdh import fk_pose
from tests.compensation import programs_support as ps
from tests.compensation.test_programs import changed_lines

Make = Callable[[multical.CalibrationResult], str]
CASES: dict[str, tuple[str, Make, ps.Joints, str]] = {
    "rapid": ("abb", ps.rapid_joint_program, ps.RAPID_JOINTS, "deg"),
    "krl": ("kuka", ps.krl_joint_program, ps.KRL_JOINTS, "deg"),
    "urscript": ("ur", ps.ur_joint_program, ps.UR_JOINTS, "rad"),
}


def _case(fmt: str, request: pytest.FixtureRequest):
    cell, make, joints, unit = CASES[fmt]
    result = request.getfixturevalue(cell)
    return result, make(result), joints, unit


def _joint_lines(text: str, fmt: str) -> set[int]:
    """The lines holding joint values, found by the test's own patterns."""
    pattern = {
        "rapid": r"jointtarget \w+ :=|MoveAbsJ \[\[",
        "krl": r"DECL (?:E6)?AXIS",
        "urscript": r"home = \[|movej\(\[",
    }[fmt]
    return {i for i, line in enumerate(text.splitlines(), 1) if re.search(pattern, line)}


def _written_q_rad(text: str, fmt: str, unit: str) -> dict[str, np.ndarray]:
    q = {t.name: np.array([float(a.text) for a in t.atoms]) for t in parse_joint_targets(text, fmt)}  # type: ignore[arg-type]
    return {k: np.deg2rad(v) if unit == "deg" else v for k, v in q.items()}


@pytest.mark.parametrize("fmt", list(CASES))
def test_as_taught_leaves_joint_targets_byte_for_byte(
    fmt: str, request: pytest.FixtureRequest
) -> None:
    result, text, _, _ = _case(fmt, request)
    out = compensate_program(text, fmt, result, result.nominal)  # type: ignore[arg-type]
    same = compensate_program(text, fmt, result, result.nominal, joint_targets="as-taught")  # type: ignore[arg-type]
    assert same == out
    lines_in, lines_out = text.splitlines(), out.text.splitlines()
    joint_lines = _joint_lines(text, fmt)
    assert len(joint_lines) == 3
    for i in joint_lines:
        assert lines_out[i - 1] == lines_in[i - 1]
    assert not joint_lines & {r.line for r in out.targets}


@pytest.mark.parametrize("fmt", list(CASES))
def test_nominal_joint_targets_land_on_the_nominal_pose(
    fmt: str, request: pytest.FixtureRequest
) -> None:
    result, text, joints, unit = _case(fmt, request)
    taught = compensate_program(text, fmt, result, result.nominal)  # type: ignore[arg-type]
    out = compensate_program(text, fmt, result, result.nominal, joint_targets="nominal")  # type: ignore[arg-type]
    # against the as-taught output, only the joint targets' numbers change
    assert changed_lines(taught.text, out.text) == _joint_lines(text, fmt)
    assert {r.name for r in out.targets} == {r.name for r in taught.targets} | set(joints)
    assert out.max_residual_mm < 1e-6
    q_out = _written_q_rad(out.text, fmt, unit)
    assert set(q_out) == set(joints)
    for name, (values, tool) in joints.items():
        q_nom = np.deg2rad(values) if unit == "deg" else np.array(values, dtype=float)
        goal = fk_pose(result.nominal.mdh, q_nom[None])[0] @ tool
        # the calibrated model is the true robot (a noise-free calibration)
        reached = fk_pose(result.robot.mdh, q_out[name][None])[0] @ tool
        assert np.linalg.norm(reached[:3, 3] - goal[:3, 3]) < 1e-6, name
        assert np.abs(reached[:3, :3].T @ goal[:3, :3] - np.eye(3)).max() < 1e-8, name
        before = fk_pose(result.robot.mdh, q_nom[None])[0] @ tool
        assert np.linalg.norm(before[:3, 3] - goal[:3, 3]) > 0.05, name  # the test can tell
        assert np.abs(q_out[name] - q_nom).max() < np.deg2rad(2.0), name  # the branch of q_nom


def test_written_joints_keep_the_files_style(
    kuka: multical.CalibrationResult, ur: multical.CalibrationResult
) -> None:
    out = compensate_program(
        ps.krl_joint_program(kuka), "krl", kuka, kuka.nominal, joint_targets="nominal"
    )
    xj1 = next(line for line in out.text.splitlines() if line.startswith("DECL E6AXIS XJ1"))
    assert re.fullmatch(
        r"DECL E6AXIS XJ1=\{(A\d -?\d+\.\d{9},){6}E1 0\.0,E2 0\.0,E3 0\.0,E4 0\.0,E5 0\.0,"
        r"E6 0\.0\} ; offline",
        xj1,
    ), xj1
    out = compensate_program(
        ps.ur_joint_program(ur), "urscript", ur, ur.nominal, joint_targets="nominal"
    )
    home = next(line for line in out.text.splitlines() if line.startswith("  home = "))
    assert re.fullmatch(r"  home = \[(-?\d\.\d{10}, ){5}-?\d\.\d{10}\]", home), home


OUT_OF_LIMITS = {
    # the joint as written, its replacement with a value outside the nominal limits, the value
    "rapid": ("[[-20.0,30.0,", "[[-20.0,170.0,", "170.0"),  # IRB 2600 axis 2: -95 to 155 deg
    "krl": ("A2 -90.0", "A2 -170.0", "-170.0"),  # KR 16 A2: -155 to 35 deg
    "urscript": ("home = [0.0, -1.57", "home = [0.0, -7.0", "-7.0"),  # UR5e: +-360 deg
}


@pytest.mark.parametrize("fmt", list(CASES))
def test_joint_target_out_of_limits_is_refused(fmt: str, request: pytest.FixtureRequest) -> None:
    result, text, _, _ = _case(fmt, request)
    old, new, value = OUT_OF_LIMITS[fmt]
    bad = text.replace(old, new, 1)
    at = bad.index(new) + new.rindex(value)
    line, column = bad.count("\n", 0, at) + 1, at - bad.rfind("\n", 0, at)
    with pytest.raises(multical.InputError) as err:
        compensate_program(bad, fmt, result, result.nominal, joint_targets="nominal")  # type: ignore[arg-type]
    message = str(err.value)
    assert message.startswith(f"line {line}, column {column}: joint target "), message
    assert "is outside the nominal joint limits" in message
    # as taught, the joint targets are not read: nothing to refuse
    compensate_program(bad, fmt, result, result.nominal)  # type: ignore[arg-type]


def test_joint_target_out_of_reach_is_refused(kuka: multical.CalibrationResult) -> None:
    """XJ1 with A3 at its lower nominal limit: the calibrated robot needs A3 beyond it."""
    lower_deg = np.rad2deg(kuka.nominal.joint_limits_rad[2, 0])
    text = ps.krl_joint_program(kuka).replace("A3 95.0", f"A3 {lower_deg:.1f}", 1)
    line = text[: text.index("DECL E6AXIS XJ1")].count("\n") + 1
    with pytest.raises(multical.InputError) as err:
        compensate_program(text, "krl", kuka, kuka.nominal, joint_targets="nominal")
    assert str(err.value).startswith(f"line {line}, column 13: joint target XJ1 is out of reach")


def test_joint_target_at_a_wrist_singularity_is_refused(kuka: multical.CalibrationResult) -> None:
    """XHOME with A5 = 0: within the limits the calibrated IK reaches that pose only on another
    elbow (measured: A2 +86 deg, A3 -174 deg away), which is refused."""
    text = ps.krl_joint_program(kuka).replace("A5 30.0", "A5 0.0", 1)
    with pytest.raises(
        multical.InputError, match=r"^line 10, column 13: joint target XHOME: .* another arm branch"
    ):
        compensate_program(text, "krl", kuka, kuka.nominal, joint_targets="nominal")


def test_joint_target_a_turn_away_is_refused(kuka: multical.CalibrationResult) -> None:
    """XJ1 with A1 at its upper nominal limit: the calibrated robot reaches that pose within
    the limits only with A1 a whole turn away (measured: -174.9 deg for 185 deg)."""
    upper_deg = np.rad2deg(kuka.nominal.joint_limits_rad[0, 1])
    text = ps.krl_joint_program(kuka).replace("XJ1={A1 12.5", f"XJ1={{A1 {upper_deg:.1f}", 1)
    line = text[: text.index("DECL E6AXIS XJ1")].count("\n") + 1
    with pytest.raises(multical.InputError) as err:
        compensate_program(text, "krl", kuka, kuka.nominal, joint_targets="nominal")
    assert str(err.value).startswith(f"line {line}, column 13: joint target XJ1: "), err.value
    assert "only with joint 1 a whole turn from its own" in str(err.value)


def test_unknown_mode_and_move_to_a_jointtarget_without_value(
    abb: multical.CalibrationResult,
) -> None:
    text = ps.rapid_joint_program(abb)
    with pytest.raises(multical.InputError, match="joint_targets: 'computed' is not one of"):
        compensate_program(text, "rapid", abb, abb.nominal, joint_targets="computed")  # type: ignore[arg-type]
    bad = text.replace("MoveAbsJ jWeld,", "MoveAbsJ jOther,", 1)
    line = bad[: bad.index("MoveAbsJ jOther")].count("\n") + 1
    with pytest.raises(
        multical.InputError, match=rf"^line {line}, column 18: MoveAbsJ target 'jOther'"
    ):
        compensate_program(bad, "rapid", abb, abb.nominal, joint_targets="nominal")
    compensate_program(bad, "rapid", abb, abb.nominal)  # as taught: not read


def test_program_of_joint_targets_only(ur: multical.CalibrationResult) -> None:
    text = "def moves():\n  movej([0.2, -1.3, 1.5, -1.6, -1.5, 0.4])\nend\n"
    with pytest.raises(multical.InputError, match="has no Cartesian targets to compensate"):
        compensate_program(text, "urscript", ur, ur.nominal)
    out = compensate_program(text, "urscript", ur, ur.nominal, joint_targets="nominal")
    assert [(r.name, r.line) for r in out.targets] == [("movej@2", 2)]
    assert changed_lines(text, out.text) == {2}
