"""Controller programs for the tests, written from nominal joints so every target is reachable
on a known branch: an ABB IRB 2600 RAPID module, a KUKA KR 16 data list, a UR5e script. Frames
and rotations are built with scipy (independent of the code under test)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

import multical
from multical.kinematics.mdh import fk_pose
from multical.planning.ik import configuration_flags, structure

Array = np.ndarray


def T(R: Rotation, p_mm: list[float]) -> Array:
    out = np.eye(4)
    out[:3, :3] = R.as_matrix()
    out[:3, 3] = p_mm
    return out


def quat(w: float, x: float, y: float, z: float) -> Rotation:
    return Rotation.from_quat([x, y, z, w])


def abc(a: float, b: float, c: float) -> Rotation:
    return Rotation.from_euler("ZYX", [a, b, c], degrees=True)


def target_in(
    result: multical.CalibrationResult, q_deg: Sequence[float], tool: Array, frame: Array
):
    """The nominal tool frame at q_deg, in the program frame; and q_rad."""
    q = np.deg2rad(q_deg)
    return np.linalg.inv(frame) @ fk_pose(result.nominal.mdh, q)[0] @ tool, q


def flags(result: multical.CalibrationResult, q: Array) -> Array:
    return configuration_flags(structure(result.nominal.mdh), q[None])[0]


# ---- RAPID ----------------------------------------------------------------------------

RAPID_TOOL = T(quat(0.9238795, 0, 0.3826834, 0), [12.5, -3.0, 210.0])
RAPID_WOBJ = T(quat(0.9659258, 0, 0, 0.2588190), [800.0, -200.0, 300.0]) @ T(
    quat(1, 0, 0, 0), [10.0, 5.0, 0.0]
)
RAPID_JOINTS_DEG = {
    "pApproach": ([20, 10, 30, 40, 50, 60], "tGun"),
    "pWeld1": ([-30, 20, -10, -100, -40, 120], "tGun"),
    "inline": ([10, 40, -20, 170, -60, -250], "tGun"),
    "pCir": ([5, 30, 0, 20, 45, 10], "tGun"),
    "pTo": ([-5, 35, -5, 25, 40, 5], "tGun"),
    "pFlange": ([60, -20, 20, 0, 70, 0], "tool0"),
}


def rapid_robtarget(result: multical.CalibrationResult, key: str) -> str:
    q_deg, tool = RAPID_JOINTS_DEG[key]
    tool_T, wobj_T = (RAPID_TOOL, RAPID_WOBJ) if tool == "tGun" else (np.eye(4), np.eye(4))
    Tt, q = target_in(result, q_deg, tool_T, wobj_T)
    x, y, z, w = Rotation.from_matrix(Tt[:3, :3]).as_quat()
    f = flags(result, q)
    cfx = 4 * (f[0] < 0) + 2 * (f[1] < 0) + (f[2] < 0)
    cf = [int(np.floor(q_deg[k] / 90)) for k in (0, 3, 5)]
    p = Tt[:3, 3]
    return (
        f"[[{p[0]:.2f},{p[1]:.2f},{p[2]:.2f}],[{w:.6f},{x:.6f},{y:.6f},{z:.6f}],"
        f"[{cf[0]},{cf[1]},{cf[2]},{cfx}],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]]"
    )


TOOLDATA = (
    "PERS tooldata tGun := "
    "[TRUE,[[12.5,-3.0,210.0],[0.9238795,0,0.3826834,0]],[2.5,[0,0,100],[1,0,0,0],0,0,0]];"
)
WOBJDATA = (
    'PERS wobjdata wTable := [FALSE,TRUE,"",'
    "[[800.0,-200.0,300.0],[0.9659258,0,0,0.2588190]],[[10.0,5.0,0.0],[1,0,0,0]]];"
)


def rapid_program(result: multical.CalibrationResult) -> tuple[str, set[int]]:
    """The module and the (1-based) lines holding robtarget values."""
    r = {k: rapid_robtarget(result, k) for k in RAPID_JOINTS_DEG}
    text = f"""MODULE Seam
    ! Cell 4 seam program: gun on the table fixture
    {TOOLDATA}
    {WOBJDATA}
    CONST robtarget pApproach := {r["pApproach"]};
    CONST robtarget pWeld1 := {r["pWeld1"]}; ! seam start
    VAR robtarget pCir := {r["pCir"]};
    PERS robtarget pTo := {r["pTo"]};
    CONST robtarget pFlange := {r["pFlange"]};
    CONST jointtarget jHome := [[0,0,0,0,30,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];

    PROC main()
        MoveAbsJ jHome, v1000, z50, tool0;
        MoveJ pApproach, v1000, z50, tGun\\WObj:=wTable;
        MoveL pWeld1, v100, fine, tGun\\WObj:=wTable;   ! weld
        MoveL {r["inline"]}, v100, z1, tGun\\WObj:=wTable;
        MoveC pCir, pTo, v100, z5, tGun\\WObj:=wTable;
        ! MoveL pNotHere, v100, z1, tGun;
        MoveJ pFlange, v500, z10, tool0;
        MoveJ pApproach, v1000, z50, tGun\\WObj:=wTable;
    ENDPROC
ENDMODULE
"""
    return text, {5, 6, 7, 8, 9, 16}


# ---- KRL ------------------------------------------------------------------------------

KRL_TOOLS = {1: T(abc(0, 30, 0), [10.0, -5.0, 180.0]), 2: T(abc(90, 0, 0), [0.0, 0.0, 120.0])}
KRL_BASES = {0: np.eye(4), 3: T(abc(15, 0, 0), [900.0, -150.0, 400.0])}
KRL_POINTS = {
    "XP1": ([20, -80, 100, 30, 40, 50], 1, 3, "int"),
    "XP2": ([-40, -60, 80, -120, -50, 200], 1, 3, "bits"),
    "XP3": ([10, -100, 120, 10, 60, -30], 2, 0, "int"),
    "XP4": ([0, -70, 90, 0, 50, 0], 2, 3, "none"),
}


def krl_point(result: multical.CalibrationResult, name: str) -> str:
    q_deg, tool, base, style = KRL_POINTS[name]
    Tt, q = target_in(result, q_deg, KRL_TOOLS[tool], KRL_BASES[base])
    a, b, c = Rotation.from_matrix(Tt[:3, :3]).as_euler("ZYX", degrees=True)
    f = flags(result, q)
    s = int(1 * (f[0] < 0) + 2 * (f[1] < 0) + 4 * (f[2] < 0))
    t = sum(1 << k for k in range(6) if q_deg[k] < 0)
    p = Tt[:3, 3]
    cart = f"X {p[0]:.3f},Y {p[1]:.3f},Z {p[2]:.3f},A {a:.4f},B {b:.4f},C {c:.4f}"
    if style == "none":
        return f"DECL POS {name}={{{cart}}}"
    st = f"S {s},T {t}" if style == "int" else f"S 'B{s:03b}',T 'B{t:06b}'"
    ext = "E1 0.0,E2 0.0,E3 0.0,E4 0.0,E5 0.0,E6 0.0"
    return f"DECL E6POS {name}={{{cart},{st},{ext}}}"


XHOME = (
    "DECL E6AXIS XHOME={A1 0.0,A2 -90.0,A3 90.0,A4 0.0,A5 30.0,A6 0.0,"
    "E1 0.0,E2 0.0,E3 0.0,E4 0.0,E5 0.0,E6 0.0}"
)


def krl_program(result: multical.CalibrationResult) -> tuple[str, set[int]]:
    p = {k: krl_point(result, k) for k in KRL_POINTS}
    text = f"""&ACCESS RVP
&REL 7
DEFDAT SEAM_K16
;FOLD EXTERNAL DECLARATIONS;%{{PE}}%MKUKATPBASIS,%CEXT,%VCOMMON,%P
;ENDFOLD (EXTERNAL DECLARATIONS)
; tool and base lines copied from $config.dat
TOOL_DATA[1]={{X 10.0,Y -5.0,Z 180.0,A 0.0,B 30.0,C 0.0}}
TOOL_DATA[2]={{X 0.0,Y 0.0,Z 120.0,A 90.0,B 0.0,C 0.0}}
BASE_DATA[3]={{X 900.0,Y -150.0,Z 400.0,A 15.0,B 0.0,C 0.0}}
{XHOME}
{p["XP1"]}
DECL FDAT FP1={{TOOL_NO 1,BASE_NO 3,IPO_FRAME #BASE,POINT2[] " ",TQ_STATE FALSE}}
DECL PDAT PPDAT1={{VEL 100.0,ACC 100.0,APO_DIST 100.0,APO_MODE #CDIS}}
{p["XP2"]} ; seam start
DECL FDAT FP2={{TOOL_NO 1,BASE_NO 3,IPO_FRAME #BASE,POINT2[] " ",TQ_STATE FALSE}}
{p["XP3"]}
DECL FDAT FP3={{TOOL_NO 2,BASE_NO 0,IPO_FRAME #BASE,POINT2[] " ",TQ_STATE FALSE}}
{p["XP4"]}
DECL FDAT FP4={{TOOL_NO 2,BASE_NO 3,IPO_FRAME #BASE}}
ENDDAT
"""
    return text, {11, 14, 16, 18}


# ---- URScript -------------------------------------------------------------------------

UR_TOOLS = [
    T(Rotation.from_rotvec([0, 0, 0]), [0.0, 0.0, 150.0]),
    T(Rotation.from_rotvec([0.1, -0.2, 0.3]), [10.0, 20.0, 200.0]),
]
UR_POSES = {
    "approach": ([0.3, -1.2, 1.4, -1.7, -1.5, 0.2], 0),
    "inline1": ([0.4, -1.1, 1.3, -1.8, -1.5, 0.3], 0),
    "seam": ([0.5, -1.0, 1.2, -1.6, -1.4, 0.1], 1),
    "via": ([0.55, -1.05, 1.25, -1.65, -1.45, 0.15], 1),
    "to": ([0.6, -1.1, 1.3, -1.7, -1.5, 0.2], 1),
}


def ur_pose(result: multical.CalibrationResult, key: str) -> str:
    q_rad, tool = UR_POSES[key]
    Tt, _ = target_in(result, list(np.rad2deg(q_rad)), UR_TOOLS[tool], np.eye(4))
    r = Rotation.from_matrix(Tt[:3, :3]).as_rotvec()
    p = Tt[:3, 3] / 1000.0
    return "p[" + ", ".join(f"{v:.5f}" for v in [*p, *r]) + "]"


def ur_program(result: multical.CalibrationResult) -> tuple[str, set[int]]:
    p = {k: ur_pose(result, k) for k in UR_POSES}
    text = f"""def seam_program():
  # UR5e seam program
  set_tcp(p[0.0, 0.0, 0.150, 0.0, 0.0, 0.0])
  home = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]
  movej(home, a=1.4, v=1.05)
  approach = {p["approach"]}
  movej(approach, a=1.4, v=1.05)
  movel({p["inline1"]}, a=1.2, v=0.25)  # seam start
  set_tcp(p[0.010, 0.020, 0.200, 0.1, -0.2, 0.3])
  global seam = {p["seam"]}
  movel(seam, a=1.2, v=0.25, r=0.001)
  movec({p["via"]}, {p["to"]}, a=1.2, v=0.1, r=0, mode=0)
  movej([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
end
"""
    return text, {6, 8, 10, 12}


# ---- joint targets --------------------------------------------------------------------
# Each program above with more joint targets, as an offline-programming system writes them:
# name -> (joints as written, in the file's unit; the tool in force, T_flange_tool).

Joints = dict[str, tuple[list[float], Array]]
EXTAX = "[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]"
RAPID_JOINTS: Joints = {
    "jHome": ([0, 0, 0, 0, 30, 0], np.eye(4)),
    "jWeld": ([-20.0, 30.0, 10.0, -45.0, 60.0, 90.0], RAPID_TOOL),
    "MoveAbsJ@15": ([15.5, 25.25, -10, 30, 45, -60], RAPID_TOOL),
}
KRL_JOINTS: Joints = {
    "XHOME": ([0.0, -90.0, 90.0, 0.0, 30.0, 0.0], np.eye(4)),
    "XJ1": ([12.5, -75.0, 95.0, 20.0, -40.0, 15.0], KRL_TOOLS[1]),
    "XJ2": ([-30, -100, 110, -15, 35, -200], np.eye(4)),
}
UR_JOINTS: Joints = {
    "home": ([0.0, -1.57, 1.57, -1.57, -1.57, 0.0], UR_TOOLS[0]),
    "movej@6": ([0.2, -1.3, 1.5, -1.6, -1.5, 0.4], UR_TOOLS[0]),
    "movej@14": ([0.0, -1.57, 1.57, -1.57, -1.57, 0.0], UR_TOOLS[1]),
}


def _joints_text(values: Sequence[float]) -> str:
    return ",".join(str(v) for v in values)


def rapid_joint_program(result: multical.CalibrationResult) -> str:
    """The RAPID module with a declared jointtarget moved to with tGun (no work object) and an
    inline one with ``\\NoEOffs`` and a work object, beside jHome (tool0)."""
    text, _ = rapid_program(result)
    weld = f"[[{_joints_text(RAPID_JOINTS['jWeld'][0])}],{EXTAX}]"
    inline = f"[[{_joints_text(RAPID_JOINTS['MoveAbsJ@15'][0])}],{EXTAX}]"
    text = _insert_after(text, "jHome := ", f"    CONST jointtarget jWeld := {weld}; ! offline\n")
    moves = (
        f"        MoveAbsJ {inline}\\NoEOffs, v500, z10, tGun\\WObj:=wTable;\n"
        "        MoveAbsJ jWeld, v100, fine, tGun;\n"
    )
    return _insert_after(text, "MoveAbsJ jHome", moves)


def krl_joint_program(result: multical.CalibrationResult) -> str:
    """The KRL data list with an E6AXIS with its FDAT (tool 1) and an AXIS in integers without
    one, beside XHOME."""
    text, _ = krl_program(result)
    j1, j2 = (_axes(KRL_JOINTS[k][0]) for k in ("XJ1", "XJ2"))
    ext = "E1 0.0,E2 0.0,E3 0.0,E4 0.0,E5 0.0,E6 0.0"
    lines = (
        f"DECL E6AXIS XJ1={{{j1},{ext}}} ; offline\n"
        "DECL FDAT FJ1={TOOL_NO 1,BASE_NO 3,IPO_FRAME #BASE}\n"
        f"DECL AXIS XJ2={{{j2}}}\n"
    )
    return _insert_after(text, "DECL E6AXIS XHOME", lines)


def ur_joint_program(result: multical.CalibrationResult) -> str:
    """The UR script with an inline joint move under the first TCP, beside ``home`` (a
    variable) and the last inline ``movej`` (the second TCP)."""
    text, _ = ur_program(result)
    q = ", ".join(str(v) for v in UR_JOINTS["movej@6"][0])
    return _insert_after(text, "movej(home", f"  movej([{q}], a=1.4, v=1.05)  # offline\n")


def _axes(values: Sequence[float]) -> str:
    return ",".join(f"A{k + 1} {v}" for k, v in enumerate(values))


def _insert_after(text: str, marker: str, lines: str) -> str:
    """``lines`` inserted after the line holding ``marker``."""
    at = text.index("\n", text.index(marker)) + 1
    return text[:at] + lines + text[at:]
