"""Compensating a controller program's Cartesian targets (docs/compensation.md).

Per target, in the program's order:

1. its tool point in the robot base: ``T_base_tool = T_base_frame @ T_frame_tool`` (the frame:
   the work object or BASE the program names, the robot base for URScript), and the flange it
   needs: ``T_base_flange = T_base_tool @ inv(T_flange_tool)`` with the program's own tool;
2. the program's branch: of the nominal model's IK solutions of that flange (and their copies
   whole turns away, within the nominal joint limits) the one whose configuration best matches
   the program's configuration data (RAPID cf, KRL S/T), ties and programs without such data
   (URScript) broken by the nearest to the previous target's joints;
3. the joints ``q`` reaching it with the calibrated (and compliant) model, on the branch nearest
   that one (:func:`multical.compensation.targets.compensate`, rigid tool: no ball sag);
4. the corrected target written back: the nominal model's flange at ``q`` with the same tool,
   in the same program frame, ``inv(T_base_frame) @ fk_nominal(q) @ T_flange_tool``, with the
   configuration data of ``q``: the nominal controller's own IK turns it back into ``q``.

A target whose compensated joints move a joint more than ``max_joint_change_deg`` (default
:data:`MAX_JOINT_CHANGE_DEG`) from the program's own is refused: a calibration changes joints
by tenths of a degree, and more happens only near a singularity, where a small correction
turns axes 4 and 6 by large opposite amounts and the robot would not move between its targets
as taught. A larger limit is the caller's explicit choice (the service audits it).

Joint targets are left as they are (``joint_targets="as-taught"``: joints taught on the robot
are where the operator put them), or read as the nominal model's (``"nominal"``: computed
offline with it): each ``q_nom``, within the nominal joint limits, means the tool point
``fk_nominal(q_nom) @ T_flange_tool``; the calibrated IK on the branch nearest ``q_nom`` gives
the joints ``q`` written back (step 3 on that pose). The IK matches the whole flange pose, so
``q`` does not depend on the tool; the tool sets only the point the residual is reported at.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from multical.compensation.programs import krl, rapid, urscript
from multical.compensation.programs.target import JointTarget, PoseTarget
from multical.compensation.programs.text import Atom, ProgramError
from multical.compensation.targets import compensate
from multical.identify.result import CalibrationResult
from multical.kinematics.mdh import fk_pose
from multical.kinematics.transforms import inv_T
from multical.measurement.errors import InputError
from multical.planning.ik import configuration_flags, solve, structure, turn_variants
from multical.robots.model import Robot

Array = NDArray[np.float64]
Format = Literal["rapid", "krl", "urscript"]
JointMode = Literal["as-taught", "nominal"]
JOINT_MODES: tuple[JointMode, ...] = ("as-taught", "nominal")
MAX_JOINT_CHANGE_DEG = 5.0
"""The largest change of a joint a compensated target may make by default, deg: a
calibration's corrections are 0.2-0.3 deg on the test cells; 5 deg is reached only within about
1 deg of the wrist singularity (axis 5 at 0)."""
PARSERS = {"rapid": rapid.parse, "krl": krl.parse, "urscript": urscript.parse}
JOINT_PARSERS = {
    "rapid": rapid.parse_joints,
    "krl": krl.parse_joints,
    "urscript": urscript.parse_joints,
}
Edits = list[tuple[Atom, str]]
EXTENSIONS: dict[str, Format] = {".mod": "rapid", ".modx": "rapid", ".prg": "rapid", ".dat": "krl",
              ".script": "urscript", ".urscript": "urscript"}  # fmt: skip


@dataclass(frozen=True)
class TargetRecord:
    """One compensated target: name as in the program, line (1-based), residual_mm the
    calibrated model's tool point at the compensated joints minus the target, reachable (always
    True in a returned program: an unreachable target is refused), joint_change_deg the
    largest change of a joint from the program's own joints (the nominal model's on the
    program's branch; a calibration's is a few tenths of a degree, more near a singularity)."""

    name: str
    line: int
    residual_mm: float
    reachable: bool
    joint_change_deg: float


@dataclass(frozen=True)
class ProgramCompensation:
    """text : the compensated program; targets : per target; max_residual_mm."""

    text: str
    targets: list[TargetRecord]
    max_residual_mm: float


def parse_program(text: str, fmt: Format) -> list[PoseTarget]:
    """The program's Cartesian targets; raises :class:`ProgramError` naming line and column."""
    if fmt not in PARSERS:
        raise InputError("format", f"{fmt!r} is not one of {', '.join(PARSERS)}")
    return PARSERS[fmt](text)


def parse_joint_targets(text: str, fmt: Format) -> list[JointTarget]:
    """The program's joint targets (those compensated when read as nominal)."""
    if fmt not in JOINT_PARSERS:
        raise InputError("format", f"{fmt!r} is not one of {', '.join(JOINT_PARSERS)}")
    return JOINT_PARSERS[fmt](text)


def program_branches(targets: list[PoseTarget], nominal: Robot) -> list[Array | None]:
    """Step 2: per target the nominal joints (6,) rad of the program's branch (None where the
    nominal model cannot reach the target)."""
    T_base_flange = np.array(
        [t.T_base_frame @ t.T_frame_tool @ inv_T(t.T_flange_tool) for t in targets]
    )
    sols = solve(nominal.mdh, T_base_flange)
    st = structure(nominal.mdh)
    prev = np.zeros(nominal.n_joints)
    out: list[Array | None] = []
    for i, t in enumerate(targets):
        if t.previous_q_rad is not None:
            prev = t.previous_q_rad
        found = [turn_variants(q, nominal.joint_limits_rad) for q in sols.q_rad[i, : sols.count[i]]]
        cands = np.concatenate(found) if found else np.zeros((0, nominal.n_joints))
        if len(cands) == 0:
            out.append(None)
            continue
        score = np.zeros(len(cands))
        if t.score is not None:
            score = t.score(cands, configuration_flags(st, cands))
        dist = np.linalg.norm(cands - prev, axis=1)
        best = cands[np.lexsort((dist, score))[0]]
        out.append(best)
        prev = best
    return out


def compensate_program(
    text: str,
    fmt: Format,
    result: CalibrationResult,
    nominal: Robot,
    *,
    joint_targets: JointMode = "as-taught",
    max_joint_change_deg: float = MAX_JOINT_CHANGE_DEG,
) -> ProgramCompensation:
    """The program with every Cartesian target compensated, and its joint targets left as they
    are or, ``joint_targets="nominal"``, compensated as the nominal model's (module doc); every
    other byte unchanged. nominal : the model the controller keeps (flange table, limits).
    A target turning a joint more than ``max_joint_change_deg`` is refused (module doc)."""
    if not (math.isfinite(max_joint_change_deg) and 0 < max_joint_change_deg <= 360):
        raise InputError(
            "max_joint_change_deg",
            f"{max_joint_change_deg!r} is not a limit in deg: give a number above 0 and at most "
            f"360 (default {MAX_JOINT_CHANGE_DEG:g})",
        )
    if joint_targets not in JOINT_MODES:
        raise InputError(
            "joint_targets", f"{joint_targets!r} is not one of {', '.join(JOINT_MODES)}"
        )
    if result.robot.n_joints != 6 or nominal.n_joints != 6:
        raise InputError("result", "program compensation needs a 6-joint robot")
    targets = parse_program(text, fmt)
    joints = parse_joint_targets(text, fmt) if joint_targets == "nominal" else []
    if not targets and not joints:
        what = "Cartesian" if joint_targets == "as-taught" else "Cartesian or joint"
        raise InputError("program", f"has no {what} targets to compensate ({fmt})")
    edits: Edits = []
    residual, change = np.zeros(0), np.zeros((0, 6))
    if targets:
        edits, residual, change = _cartesian_edits(text, targets, result, nominal)
    if joints:
        joint_edits, joint_residual, joint_change = _joint_edits(text, joints, result, nominal)
        edits += joint_edits
        residual = np.concatenate([residual, joint_residual])
        change = np.concatenate([change, joint_change])
    out = text
    for atom, new in sorted(edits, key=lambda e: e[0].start, reverse=True):
        out = out[: atom.start] + new + out[atom.end :]
    items: list[PoseTarget | JointTarget] = [*targets, *joints]
    order = np.argsort([t.offset for t in items], kind="stable")
    _check_change(text, [items[i] for i in order], change[order], max_joint_change_deg)
    records = [
        TargetRecord(
            items[i].name,
            text.count("\n", 0, items[i].offset) + 1,
            float(residual[i]),
            True,
            float(np.rad2deg(np.abs(change[i]).max())),
        )
        for i in order
    ]
    return ProgramCompensation(out, records, float(residual.max()))


def _cartesian_edits(
    text: str, targets: list[PoseTarget], result: CalibrationResult, nominal: Robot
) -> tuple[Edits, Array, Array]:
    """Steps 2 to 4 for the Cartesian targets: the edits, the residuals (n,) mm and each
    target's joint changes (n, 6) rad from the program's branch (0 where the nominal model
    does not reach it: no joints of its own)."""
    seeds = program_branches(targets, nominal)
    prev = np.zeros(6)
    seed = np.zeros((len(targets), 6))
    for i, s in enumerate(seeds):
        prev = prev if s is None else s
        seed[i] = prev
    T_base_tool = np.array([t.T_base_frame @ t.T_frame_tool for t in targets])
    T_flange_tool = np.array([t.T_flange_tool for t in targets])
    q, residual = _calibrated(text, targets, "target", result, T_base_tool, T_flange_tool, seed)
    own = np.array([s is not None for s in seeds])
    _check_branch(text, [t for t, o in zip(targets, own, strict=True) if o], "target",
                  seed[own], q[own], nominal)  # fmt: skip
    change = np.where(own[:, None], q - seed, 0.0)
    corrected_T_base_tool = fk_pose(nominal.mdh, q) @ T_flange_tool
    flags = configuration_flags(structure(nominal.mdh), q)
    edits: Edits = []
    for i, t in enumerate(targets):
        T_frame_tool = inv_T(t.T_base_frame) @ corrected_T_base_tool[i]
        edits += t.render(T_frame_tool, q[i], flags[i])
    return edits, residual, change


def _joint_edits(
    text: str, joints: list[JointTarget], result: CalibrationResult, nominal: Robot
) -> tuple[Edits, Array, Array]:
    """The joint targets read as the nominal model's: the edits, the residuals (m,) mm and
    the joint changes (m, 6) rad."""
    q_nom = np.array([t.q_rad() for t in joints])
    _check_limits(text, joints, q_nom, nominal)
    T_flange_tool = np.array([t.T_flange_tool for t in joints])
    T_base_tool = fk_pose(nominal.mdh, q_nom) @ T_flange_tool
    q, residual = _calibrated(
        text, joints, "joint target", result, T_base_tool, T_flange_tool, q_nom
    )
    _check_branch(text, joints, "joint target", q_nom, q, nominal)
    edits = [e for t, qi in zip(joints, q, strict=True) for e in t.render(qi)]
    return edits, residual, q - q_nom


def _check_limits(text: str, joints: list[JointTarget], q_nom: Array, nominal: Robot) -> None:
    """Refuse the first joint (m, 6) rad outside the nominal joint limits, at its value."""
    lo, hi = nominal.joint_limits_rad[:, 0], nominal.joint_limits_rad[:, 1]
    outside = np.argwhere((q_nom < lo) | (q_nom > hi))
    if len(outside) == 0:
        return
    i, k = outside[0]
    t = joints[i]
    lim = np.rad2deg([lo[k], hi[k]]) if t.unit == "deg" else np.array([lo[k], hi[k]])
    raise ProgramError(
        text,
        t.atoms[k].start,
        f"joint target {t.name}: joint {k + 1} = {t.atoms[k].text} {t.unit} is outside the "
        f"nominal joint limits [{lim[0]:g}, {lim[1]:g}] {t.unit}; a joint target read as "
        "nominal must be one the nominal model allows",
    )


def _check_branch(
    text: str,
    items: Sequence[PoseTarget | JointTarget],
    what: str,
    q_nom: Array,
    q: Array,
    nominal: Robot,
) -> None:
    """Refuse a target whose compensated joints q (m, 6) rad are not on the branch of the
    program's own q_nom (m, 6): another shoulder or elbow, or a joint a whole turn away. At a
    joint limit, or near a singularity (axis 5 near 0), the calibrated IK may find the pose
    only there: a Cartesian target's rewritten configuration data would then send the
    controller elsewhere than the program went, a joint target's joints likewise."""
    st = structure(nominal.mdh)
    other_arm = np.any(
        configuration_flags(st, q_nom)[:, :2] != configuration_flags(st, q)[:, :2], axis=1
    )
    turned = np.abs(q - q_nom) > np.pi
    bad = np.flatnonzero(other_arm | np.any(turned, axis=1))
    if len(bad) == 0:
        return
    i = bad[0]
    t = items[i]
    if other_arm[i]:
        where = "only on another arm branch (shoulder or elbow)"
    else:
        k = int(np.flatnonzero(turned[i])[0])
        where = f"only with joint {k + 1} a whole turn from its own"
    raise ProgramError(
        text,
        t.offset,
        f"{what} {t.name}: within its joint limits the calibrated robot reaches its pose "
        f"{where}: it is at a joint limit or near a singularity (axis 5 at 0 deg); move it"
        + (", or leave the joint targets as taught" if what == "joint target" else ""),
    )


def _check_change(
    text: str, items: Sequence[PoseTarget | JointTarget], change_rad: Array, limit_deg: float
) -> None:
    """Refuse the first target (text order) whose joint changes ``change_rad`` (n, 6) pass
    ``limit_deg`` (module doc), naming the joint, its change and the way out."""
    change_deg = np.rad2deg(np.abs(change_rad)).reshape(-1, 6)
    bad = np.flatnonzero(change_deg.max(axis=1, initial=0.0) > limit_deg)
    if len(bad) == 0:
        return
    i = int(bad[0])
    t = items[i]
    k = int(np.argmax(change_deg[i]))
    what = "joint target" if isinstance(t, JointTarget) else "target"
    raise ProgramError(
        text,
        t.offset,
        f"{what} {t.name}: compensated, joint {k + 1} turns {change_deg[i, k]:.1f} deg from the "
        f"program's own (the limit is {limit_deg:g} deg; a calibration's corrections are "
        "tenths of a degree): near a singularity (axis 5 near 0 deg) a small correction turns "
        "axes 4 and 6 by large opposite amounts, and the robot would not move between its "
        "targets as taught; move the target away from the singularity, or allow "
        f"{math.ceil(change_deg[i].max()):g} deg with max_joint_change_deg (an explicit "
        "override: check the path before running it)",
    )


def _calibrated(
    text: str,
    items: Sequence[PoseTarget | JointTarget],
    what: str,
    result: CalibrationResult,
    T_base_tool: Array,
    T_flange_tool: Array,
    seed_q_rad: Array,
) -> tuple[Array, Array]:
    """Step 3: the joints q (n, 6) rad putting tools T_flange_tool (n, 4, 4) at T_base_tool
    (n, 4, 4) (base frame, mm) with the calibrated model, on the branch nearest seed_q_rad
    (n, 6); and the residual (n,) mm of the tool point. One out of reach is refused."""
    # the calibrated TCP model carries the rod; its frame is fixed to the flange
    zero = np.zeros(6)
    T_flange_rod = inv_T(fk_pose(result.robot.mdh, zero)) @ fk_pose(result.tcp_mdh, zero)
    T_base_rod = T_base_tool @ inv_T(T_flange_tool) @ T_flange_rod
    comp = compensate(result, T_base_rod, seed_q_rad, ball_sag=False)
    for t, ok in zip(items, comp.reachable, strict=True):
        if not ok:
            raise ProgramError(
                text,
                t.offset,
                f"{what} {t.name} is out of reach of the calibrated robot within its joint "
                "limits; move it or widen the limits",
            )
    reached = fk_pose(result.robot.mdh, comp.q_link_rad) @ T_flange_tool
    return comp.q_rad, np.linalg.norm(reached[:, :3, 3] - T_base_tool[:, :3, 3], axis=1)
