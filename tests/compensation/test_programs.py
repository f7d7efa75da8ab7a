"""Controller programs compensated in place (RAPID on an IRB 2600, KRL on a KR 16, URScript on
a UR5e): only the target values change, and the nominal controller given the compensated
program drives the true robot (here the calibrated model) onto the program's intended points."""

from __future__ import annotations

import re
from collections.abc import Callable

import numpy as np
import pytest

import multical
from multical.compensation import compensate_program
from multical.compensation.programs import parse_program
from multical.compensation.programs.core import program_branches
from multical.kinematics.mdh import fk_pose
from multical.planning.ik import configuration_flags, structure
from tests.compensation import programs_support as ps

NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


def landing_mm(result: multical.CalibrationResult, text: str, fmt: str) -> np.ndarray:
    """Per target of ``text``: the nominal controller's joints for it (its IK on the branch the
    configuration data names), run on the true robot: (n, 4, 4) tool frames reached, mm."""
    targets = parse_program(text, fmt)  # type: ignore[arg-type]
    q = np.array(program_branches(targets, result.nominal))
    tool = np.array([t.T_flange_tool for t in targets])
    reached = fk_pose(result.robot.mdh, q) @ tool
    return reached


def intended(text: str, fmt: str) -> np.ndarray:
    return np.array([t.T_base_frame @ t.T_frame_tool for t in parse_program(text, fmt)])  # type: ignore[arg-type]


def changed_lines(a: str, b: str) -> set[int]:
    la, lb = a.splitlines(keepends=True), b.splitlines(keepends=True)
    assert len(la) == len(lb)
    out = set()
    for i, (x, y) in enumerate(zip(la, lb, strict=True), start=1):
        if x != y:
            # the same line with other numbers: nothing but values changed
            assert NUMBER.sub("#", x) == NUMBER.sub("#", y), (x, y)
            out.add(i)
    return out


CASES: dict[str, tuple[str, Callable[[multical.CalibrationResult], tuple[str, set[int]]]]] = {
    "rapid": ("abb", ps.rapid_program),
    "krl": ("kuka", ps.krl_program),
    "urscript": ("ur", ps.ur_program),
}


@pytest.mark.parametrize("fmt", list(CASES))
def test_program_lands_on_the_intended_points(fmt: str, request: pytest.FixtureRequest) -> None:
    cell, make = CASES[fmt]
    result = request.getfixturevalue(cell)
    text, target_lines = make(result)
    out = compensate_program(text, fmt, result, result.nominal)  # type: ignore[arg-type]
    assert changed_lines(text, out.text) == target_lines
    assert {r.line for r in out.targets} == target_lines
    goal = intended(text, fmt)
    reached = landing_mm(result, out.text, fmt)
    miss = np.linalg.norm(reached[:, :3, 3] - goal[:, :3, 3], axis=1)
    assert miss.max() < 1e-6, miss
    R_err = np.einsum("nji,njk->nik", reached[:, :3, :3], goal[:, :3, :3])
    assert np.abs(R_err - np.eye(3)).max() < 1e-8  # rotation within ~1e-8 rad
    assert out.max_residual_mm < 1e-6 and all(r.reachable for r in out.targets)
    # the uncompensated program misses: the test can tell
    before = landing_mm(result, text, fmt)
    assert np.linalg.norm(before[:, :3, 3] - goal[:, :3, 3], axis=1).min() > 0.05


def test_rapid_configuration_is_the_branch_written(abb: multical.CalibrationResult) -> None:
    text, _ = ps.rapid_program(abb)
    out = compensate_program(text, "rapid", abb, abb.nominal)
    targets = parse_program(out.text, "rapid")
    q = np.array(program_branches(targets, abb.nominal))
    f = configuration_flags(structure(abb.nominal.mdh), q)
    conf = re.findall(r"\],\[(-?\d+),(-?\d+),(-?\d+),(\d)\],\[9E", out.text)
    # declared targets first in the text, the inline one last: the text order of the parser
    assert len(conf) == len(targets)
    for qi, fi, c in zip(q, f, conf, strict=True):
        cf = [int(np.floor(np.rad2deg(qi[k]) / 90 + 1e-9)) for k in (0, 3, 5)]
        cfx = 4 * (fi[0] < 0) + 2 * (fi[1] < 0) + (fi[2] < 0)
        assert [int(v) for v in c] == [*cf, cfx]
    assert len({c[3] for c in conf}) >= 2  # several branches in the program


def test_krl_keeps_bit_strings_and_decimals(kuka: multical.CalibrationResult) -> None:
    text, _ = ps.krl_program(kuka)
    out = compensate_program(text, "krl", kuka, kuka.nominal)
    xp2 = next(line for line in out.text.splitlines() if line.startswith("DECL E6POS XP2"))
    assert re.search(r"S 'B[01]{3}',T 'B[01]{6}'", xp2)
    assert xp2.endswith("; seam start")
    assert re.search(r"X -?\d+\.\d{6},", xp2)  # 3 decimals in the file; 6 at least written
    assert "TOOL_DATA[1]={X 10.0,Y -5.0,Z 180.0,A 0.0,B 30.0,C 0.0}" in out.text


MALFORMED = {
    "rapid": [
        ("CONST robtarget pApproach := [[398.05,528.26],", "pApproach", 5, 36),
        ("tGun\\WObj:=wTable;   ! weld", "tBad\\WObj:=wTable;   ! weld", 15, 35),
        ("MoveL pWeld1,", "MoveL Offs(pWeld1,0,0,10),", 15, 15),
        ("MoveJ pFlange, v500, z10, tool0;", "pFlange := CRobT();", 19, 9),
        ("[0.9238795,0,0.3826834,0]]", "[0.9,0,0.38,0]]", 3, 53),
        ("        MoveJ pFlange, v500, z10, tool0;\n", "", 9, 21),
        ("v1000, z50, tGun\\WObj:=wTable;\n    ENDPROC", "v1000, z50, tool0;\n    ENDPROC", 20, 15),
        (",[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];\n    PERS", "];\n    PERS", 7, 27),
        ("PERS wobjdata wTable := [FALSE,TRUE,", "PERS wobjdata wTable := [TRUE,TRUE,", 4, 30),
    ],
    "krl": [
        ("DECL FDAT FP3=", "DECL FDAT FQ3=", 16, 12),
        ("{TOOL_NO 2,BASE_NO 0", "{TOOL_NO 5,BASE_NO 0", 17, 24),
        ("IPO_FRAME #BASE}", "IPO_FRAME #TCP}", 19, 46),
        (",Y ", ",Y abc", 7, 24),
        ("IPO_FRAME #BASE}", "IPO_FRAME #BASE", 19, 15),
        (",T ", ".5,T ", 11, 83),
    ],
    "urscript": [
        ("movel(seam,", "movel(pose_trans(seam, p[0,0,0.01,0,0,0]),", 11, 9),
        ("  set_tcp(p[0.0, 0.0, 0.150, 0.0, 0.0, 0.0])\n", "", 6, 9),
        ("movej(approach, a", "movej(pose_inv(approach), a", 7, 9),
        ("  movej(approach,", "  approach = p[0.1, 0.2, 0.3, 0, 0, 0]\n  movej(approach,", 7, 3),
        ("movej(approach, a", "movej(home, a", 6, 3),
        ("movel(seam,", "movel(approach,", 11, 9),
    ],
}


def _break(text: str, old: str, new: str) -> str:
    if old.endswith("[[398.05,528.26],"):
        # cut a robtarget's trans to two values
        return re.sub(r"(pApproach := \[\[[^,]+,[^,]+),[^\]]+\]", r"\1]", text, count=1)
    assert old in text, old
    return text.replace(old, new, 1)


@pytest.mark.parametrize(
    ("fmt", "case"), [(f, i) for f, cases in MALFORMED.items() for i in range(len(cases))]
)
def test_malformed_programs_name_line_and_column(
    fmt: str, case: int, request: pytest.FixtureRequest
) -> None:
    cell, make = CASES[fmt]
    result = request.getfixturevalue(cell)
    text, _ = make(result)
    old, new, line, column = MALFORMED[fmt][case]
    bad = _break(text, old, new)
    with pytest.raises(multical.InputError) as err:
        compensate_program(bad, fmt, result, result.nominal)  # type: ignore[arg-type]
    assert str(err.value).startswith(f"line {line}, column {column}:"), str(err.value)


@pytest.mark.parametrize(
    ("fmt", "old", "new"),
    [
        ("rapid", "pApproach := [[", "pApproach := [[1e999"),
        ("krl", ",Y ", ",Y 1e999"),
        ("urscript", "approach = p[", "approach = p[-1e999"),
    ],
)
def test_a_number_beyond_float_range_is_refused(
    fmt: str, old: str, new: str, request: pytest.FixtureRequest
) -> None:
    # 1e999 reads as inf: it went on to a "target out of reach" as if it were a far point
    cell, make = CASES[fmt]
    result = request.getfixturevalue(cell)
    text, _ = make(result)
    bad = re.sub(re.escape(old) + r"-?[0-9.]+", lambda _: new, text, count=1)
    assert bad != text
    with pytest.raises(multical.InputError, match="is not a finite number"):
        compensate_program(bad, fmt, result, result.nominal)  # type: ignore[arg-type]


def test_out_of_reach_target_is_refused(ur: multical.CalibrationResult) -> None:
    text, _ = ps.ur_program(ur)
    bad = re.sub(r"approach = p\[[^,]+", "approach = p[3.5", text, count=1)
    with pytest.raises(multical.InputError, match=r"line 6, column 3: target approach is out of"):
        compensate_program(bad, "urscript", ur, ur.nominal)


def test_a_target_at_a_joint_limit_is_refused_not_turned(
    kuka: multical.CalibrationResult, monkeypatch: pytest.MonkeyPatch
) -> None:
    # XP1 at A1 = 184.999 deg, 0.001 deg inside the KR 16's limit: its correction (+0.2 deg)
    # passes the limit, and the copy within the limits is a whole turn away; the program was
    # rewritten with T 3 for T 2 (A1 negative): the controller would turn A1 by 360 deg
    monkeypatch.setitem(ps.KRL_POINTS, "XP1", ([184.999, -80, 100, 30, 40, 50], 1, 3, "int"))
    text, _ = ps.krl_program(kuka)
    with pytest.raises(
        multical.InputError, match=r"^line 11, column 12: target XP1: .* joint 1 a whole turn"
    ):
        compensate_program(text, "krl", kuka, kuka.nominal)
    # the other side of the range: the correction points inwards, nothing is refused, and
    # every target reports its largest joint change (a calibration's few tenths of a degree)
    monkeypatch.setitem(ps.KRL_POINTS, "XP1", ([-184.999, -80, 100, 30, 40, 50], 1, 3, "int"))
    text, _ = ps.krl_program(kuka)
    out = compensate_program(text, "krl", kuka, kuka.nominal)
    assert [t.name for t in out.targets] == ["XP1", "XP2", "XP3", "XP4"]
    assert all(0.01 < t.joint_change_deg < 1.0 for t in out.targets), out.targets


def test_a_target_near_the_wrist_singularity_is_refused_unless_allowed(
    kuka: multical.CalibrationResult, monkeypatch: pytest.MonkeyPatch
) -> None:
    # XP1 with axis 5 at 0.3 deg: the calibration's ~0.25 deg correction turns axes 4 and 6 by
    # ~16 deg the opposite ways; at 2 deg the same correction is 2.5 deg, within the default
    for a5, change in ((2.0, (2.0, 3.0)), (0.3, (15.0, 17.0))):
        monkeypatch.setitem(ps.KRL_POINTS, "XP1", ([20, -80, 100, 30, a5, 50], 1, 3, "int"))
        text, _ = ps.krl_program(kuka)
        if a5 == 0.3:
            with pytest.raises(
                multical.InputError,
                match=r"^line 11, column 12: target XP1: compensated, joint 4 turns 15\.8 deg .*"
                r"limit is 5 deg.*allow 16 deg with max_joint_change_deg",
            ):
                compensate_program(text, "krl", kuka, kuka.nominal)
            with pytest.raises(multical.InputError, match=r"turns 15\.8 deg .*limit is 15 deg"):
                compensate_program(text, "krl", kuka, kuka.nominal, max_joint_change_deg=15)
        out = compensate_program(text, "krl", kuka, kuka.nominal, max_joint_change_deg=16)
        xp1 = next(t for t in out.targets if t.name == "XP1")
        assert change[0] < xp1.joint_change_deg < change[1], xp1
        assert all(t.joint_change_deg < 1.0 for t in out.targets if t.name != "XP1")
    for bad in (0.0, -1.0, float("nan"), float("inf"), 361.0):
        with pytest.raises(multical.InputError, match=r"^max_joint_change_deg: .*above 0"):
            compensate_program(text, "krl", kuka, kuka.nominal, max_joint_change_deg=bad)


def test_a_joint_target_read_as_nominal_near_the_singularity_is_refused(
    kuka: multical.CalibrationResult, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(ps.KRL_JOINTS, "XJ2", ([-30, -100, 110, -15, 0.3, -200], np.eye(4)))
    text = ps.krl_joint_program(kuka)
    out = compensate_program(text, "krl", kuka, kuka.nominal)  # as taught: kept, not checked
    assert "XJ2" not in [t.name for t in out.targets]
    with pytest.raises(multical.InputError, match=r"joint target XJ2: compensated, joint \d"):
        compensate_program(text, "krl", kuka, kuka.nominal, joint_targets="nominal")


def test_compliant_robot_reached_through_a_program() -> None:
    """The paper's TX90 with joint compliance, rod sag and measurement noise, calibrated with
    the compliant model: the compensated RAPID program's tool points land within 0.05 mm on
    the virtual robot (its links deflected by gravity), where the original misses by mm."""
    from multical.simulate.session import paper_virtual_robot, simulate_session

    vr = paper_virtual_robot(np.random.default_rng(3))
    session, _ = simulate_session(virtual=vr, per_position=8, seed=4)
    result = multical.calibrate(session, model="compliant", identify_rod_sag=True)
    text, _ = ps.rapid_program(result)
    out = compensate_program(text, "rapid", result, result.nominal)
    goal = intended(text, "rapid")

    def miss_mm(program: str) -> np.ndarray:
        targets = parse_program(program, "rapid")
        q = np.array(program_branches(targets, result.nominal))
        tool = np.array([t.T_flange_tool for t in targets])
        true_flange_mdh = vr.rod.flange_mdh(vr.tcp_mdh)
        T = fk_pose(true_flange_mdh, vr.link_angles_rad(q)) @ tool
        return np.linalg.norm(T[:, :3, 3] - goal[:, :3, 3], axis=1)

    assert miss_mm(out.text).max() < 0.05
    assert miss_mm(text).min() > 1.0


def test_urscript_branch_follows_the_joint_move_before(ur: multical.CalibrationResult) -> None:
    """``movej(home)`` then ``movej(approach)``: the controller starts from home, so the
    approach's branch is the nominal solution nearest home (not nearest zero)."""
    from multical.kinematics.transforms import inv_T
    from multical.planning.ik import solve, turn_variants

    text, _ = ps.ur_program(ur)
    home = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    targets = parse_program(text, "urscript")
    assert targets[0].name == "approach"
    np.testing.assert_array_equal(targets[0].previous_q_rad, home)
    t = targets[0]
    sols = solve(ur.nominal.mdh, (t.T_frame_tool @ inv_T(t.T_flange_tool))[None])
    cands = np.concatenate(
        [turn_variants(q, ur.nominal.joint_limits_rad) for q in sols.q_rad[0, : sols.count[0]]]
    )
    nearest_home = cands[np.argmin(np.linalg.norm(cands - home, axis=1))]
    nearest_zero = cands[np.argmin(np.linalg.norm(cands, axis=1))]
    assert not np.allclose(nearest_home, nearest_zero)  # the test can tell them apart
    branches = program_branches(targets, ur.nominal)[0]
    assert branches is not None
    np.testing.assert_allclose(branches, nearest_home)


def test_rapid_layouts(abb: multical.CalibrationResult) -> None:
    """Lower-case instructions, LOCAL/TASK declarations, a robtarget over three lines with
    spaces, integer coordinates, ``\\Conc`` and optional arguments, a header and tabs, and a
    stationary tool that no move uses (refused only where used)."""
    p1 = ps.rapid_robtarget(abb, "pApproach")
    p10 = ps.rapid_robtarget(abb, "pFlange").replace(",", " , ").replace("] , [", "] ,\n\t\t[")
    p1 = re.sub(r"\[\[([-\d]+)\.\d+,", r"[[\1,", p1)  # x written as an integer
    text = (
        "%%%\n  VERSION:1\n%%%\nMODULE Edge(SYSMODULE)\n"
        f"\t{ps.TOOLDATA}\n\t{ps.WOBJDATA}\n"
        f"\tLOCAL CONST robtarget p1:={p1};\n"
        f"\tTASK PERS robtarget p10 := {p10} ;\n"
        "\tPERS tooldata tFixed := [FALSE,[[0,0,0],[1,0,0,0]],[1,[0,0,1],[1,0,0,0],0,0,0]];\n"
        "\tproc main()\n"
        "\t\tmovel p1,v100,z10,tGun\\WObj:=wTable;\n"
        "\t\tMoveJ \\Conc, p10, v1000\\V:=1200, z50\\Inpos:=inpos20, tool0 \\WObj:=wobj0;\n"
        "\tENDPROC\nENDMODULE\n"
    )
    out = compensate_program(text, "rapid", abb, abb.nominal)
    assert changed_lines(text, out.text) == {7, 8, 9, 10}
    assert re.search(r"p1:=\[\[-?\d+\.\d{6},", out.text)
    reached = landing_mm(abb, out.text, "rapid")
    goal = intended(text, "rapid")
    assert np.linalg.norm(reached[:, :3, 3] - goal[:, :3, 3], axis=1).max() < 1e-6
