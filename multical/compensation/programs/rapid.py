"""ABB RAPID modules (``.mod``): robtargets, the tooldata and wobjdata they are moved with.

- ``CONST|PERS|VAR robtarget name := [[x,y,z],[q1,q2,q3,q4],[cf1,cf4,cf6,cfx],[eax_a..f]];``
  (mm; quaternion ``q1 = w``; cf1, cf4, cf6 the quarter turn of axes 1, 4, 6,
  ``floor(q / 90 deg)``; cfx the branch, bit 2 wrist centre behind axis 1, bit 1 behind the
  lower arm (elbow), bit 0 axis 5 negative), and robtargets written inline in a move.
- ``tooldata name := [robhold, [[x,y,z],[q1..q4]], load]``: the tool frame ``tframe`` in the
  flange; ``tool0`` is the flange. ``wobjdata name := [robhold, ufprog, ufmec, uframe,
  oframe]``: a target lies in ``uframe @ oframe``; ``wobj0`` is the base (world = base).
- A robtarget takes the tool and work object of the ``MoveL``, ``MoveJ`` or ``MoveC`` that
  moves to it (``MoveC`` has two). Used with two different ones, used anywhere else (an
  ``Offs`` or ``RelTool`` expression, an assignment, another instruction), or never moved to,
  its frames are unknown: refused. A move with a stationary tool or a work object held by the
  robot or moved by a mechanical unit, robtarget arrays: refused.
- ``jointtarget name := [[j1..j6],[eax_a..f]]`` (deg) and jointtargets written inline in a
  ``MoveAbsJ``: left as they are, or, with joint targets read as nominal
  (:func:`parse_joints`), every one a ``MoveAbsJ`` of the module moves to, with that move's
  tool (the flange where it is not declared here or not held by the robot).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from multical.compensation.programs.target import JointTarget, PoseTarget
from multical.compensation.programs.text import (
    Atom,
    Node,
    ProgramError,
    R_from_quaternion_wxyz,
    format_like,
    mask,
    numbers,
    parse_list,
    quaternion_wxyz_from_R,
    split_args,
)
from multical.kinematics.transforms import make_T

Array = NDArray[np.float64]

DECL = re.compile(
    r"\b(?:(?:LOCAL|TASK)\s+)?(CONST|PERS|VAR)\s+(robtarget|tooldata|wobjdata)\s+(\w+)\s*",
    re.IGNORECASE,
)
MOVE = re.compile(r"(?<![\w.])(Move(?:L|J|C))\b([^;]*);", re.IGNORECASE)
JOINT_DECL = re.compile(
    r"\b(?:(?:LOCAL|TASK)\s+)?(?:CONST|PERS|VAR)\s+jointtarget\s+(\w+)\s*", re.IGNORECASE
)
MOVE_ABSJ = re.compile(r"(?<![\w.])MoveAbsJ\b([^;]*);", re.IGNORECASE)
IDENT = re.compile(r"^[A-Za-z_]\w*$")


@dataclass(frozen=True)
class Robtarget:
    name: str
    offset: int
    trans: list[Atom]
    rot: list[Atom]
    conf: list[Atom]


def _frame(src: str, node: Node, what: str, at: int) -> Array:
    if isinstance(node, Atom) or len(node) != 2:
        raise ProgramError(src, at, f"{what} must be [[x,y,z],[q1,q2,q3,q4]]")
    p = [a.number(src, what) for a in numbers(src, node[0], 3, f"{what}.trans", at)]
    rot = numbers(src, node[1], 4, f"{what}.rot", at)
    q = np.array([a.number(src, what) for a in rot])
    _unit(src, q, what, rot[0].start)
    return make_T(R_from_quaternion_wxyz(q), np.array(p))


def _unit(src: str, q: Array, what: str, at: int) -> None:
    if abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise ProgramError(
            src, at, f"{what}: quaternion norm {np.linalg.norm(q):.4f} is not 1; normalise it"
        )


def _robtarget(src: str, masked: str, i: int, name: str, offset: int) -> tuple[Robtarget, int]:
    tree, end = parse_list(src, masked, i, f"robtarget {name}")
    if len(tree) != 4:
        raise ProgramError(
            src, i, f"robtarget {name} must have 4 parts [trans, rot, robconf, extax]"
        )
    trans = numbers(src, tree[0], 3, f"robtarget {name} trans", i)
    rot = numbers(src, tree[1], 4, f"robtarget {name} rot", i)
    conf = numbers(src, tree[2], 4, f"robtarget {name} robconf", i)
    for k, a in enumerate(conf):
        a.integer(src, f"robtarget {name} robconf[{k + 1}]")
    numbers(src, tree[3], 6, f"robtarget {name} extax", i)
    q = np.array([a.number(src, "") for a in rot])
    _unit(src, q, f"robtarget {name}", rot[0].start)
    return Robtarget(name, offset, trans, rot, conf), end


def _positional(masked: str, spans: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Positional arguments: optional ones (``\\Conc``, ``\\WObj:=w`` after the tool) cut."""
    out = []
    for s, e in spans:
        seg = masked[s:e]
        depth, cut = 0, len(seg)
        for k, c in enumerate(seg):
            if c in "[(":
                depth += 1
            elif c in "])":
                depth -= 1
            elif c == "\\" and depth == 0:
                cut = k
                break
        lead = len(seg) - len(seg.lstrip())
        if seg[:cut].strip():
            out.append((s + lead, s + len(seg[:cut].rstrip())))
    return out


Frames = dict[str, Array | ProgramError]
"""Declared tools or work objects by lower-case name: the frame, or the refusal to raise where
a target is moved to with it."""


def _declarations(src: str, masked: str) -> tuple[Frames, Frames, dict[str, Robtarget], set[int]]:
    """The module's tooldata, wobjdata and robtargets, and the offsets of declared names."""
    tools: Frames = {"tool0": np.eye(4)}
    wobjs: Frames = {"wobj0": np.eye(4)}
    declared: dict[str, Robtarget] = {}
    decl_names: set[int] = set()
    for m in DECL.finditer(masked):
        kind, name = m.group(2).lower(), m.group(3)
        decl_names.add(m.start(3))
        j = m.end()
        if masked.startswith("{", j):
            raise ProgramError(src, j, f"{kind} array {name}: arrays are not supported")
        if not masked.startswith(":=", j):
            if kind == "robtarget":
                raise ProgramError(src, j, f"robtarget {name} has no value (':=' missing)")
            continue
        j += 2
        while masked[j].isspace():
            j += 1
        key = name.lower()
        if kind == "robtarget":
            rt, _ = _robtarget(src, masked, j, name, m.start(3))
            declared[key] = rt
            continue
        tree, _ = parse_list(src, masked, j, f"{kind} {name}")
        if kind == "tooldata":
            hold = tree[0] if tree else None
            if len(tree) != 3 or not isinstance(hold, Atom):
                raise ProgramError(src, j, f"tooldata {name} must be [robhold, tframe, tload]")
            tools[key] = _frame(src, tree[1], f"tooldata {name} tframe", j)
            if hold.text.upper() != "TRUE":  # refused where a target is moved to with it
                tools[key] = ProgramError(
                    src,
                    hold.start,
                    f"tooldata {name}: a stationary tool (robhold FALSE) cannot be compensated; "
                    "only a tool held by the robot (robhold TRUE)",
                )
        else:
            if len(tree) != 5 or not all(isinstance(a, Atom) for a in tree[:3]):
                raise ProgramError(
                    src, j, f"wobjdata {name} must be [robhold, ufprog, ufmec, uframe, oframe]"
                )
            hold, prog = tree[0], tree[1]
            assert isinstance(hold, Atom) and isinstance(prog, Atom)
            uf = _frame(src, tree[3], f"wobjdata {name} uframe", j)
            of = _frame(src, tree[4], f"wobjdata {name} oframe", j)
            wobjs[key] = uf @ of
            if hold.text.upper() != "FALSE" or prog.text.upper() != "TRUE":
                wobjs[key] = ProgramError(
                    src,
                    hold.start,
                    f"wobjdata {name}: only a fixed work object (robhold FALSE, ufprog TRUE) "
                    "can be compensated",
                )
    return tools, wobjs, declared, decl_names


def parse(src: str) -> list[PoseTarget]:
    masked = mask(src, "!")
    tools, wobjs, declared, decl_names = _declarations(src, masked)
    uses: dict[str, tuple[str, str, int]] = {}
    targets: list[PoseTarget] = []
    used_at: set[int] = set()
    for m in MOVE.finditer(masked):
        instr = m.group(1)
        a0, a1 = m.start(2), m.end(2)
        pos = _positional(masked, split_args(masked, a0, a1))
        n_targets = 2 if instr.lower() == "movec" else 1
        if len(pos) < n_targets + 3:
            raise ProgramError(src, m.start(), f"{instr}: expected target, speed, zone and tool")
        ts, te = pos[n_targets + 2]
        tool = masked[ts:te].strip()
        wm = re.search(r"\\WObj\s*:=\s*(\w+)", masked[a0:a1], re.IGNORECASE)
        wobj = wm.group(1) if wm else "wobj0"
        for name_, table, at in ((tool, tools, ts), (wobj, wobjs, a0 + wm.start(1) if wm else a0)):
            if not IDENT.match(name_) or name_.lower() not in table:
                kind = "tooldata" if table is tools else "wobjdata"
                raise ProgramError(
                    src, at, f"{instr}: {kind} {name_!r} is not declared in this module"
                )
        tool_T, wobj_T = tools[tool.lower()], wobjs[wobj.lower()]
        for refusal in (tool_T, wobj_T):
            if isinstance(refusal, ProgramError):
                raise refusal
        assert not isinstance(tool_T, ProgramError) and not isinstance(wobj_T, ProgramError)
        frames = (tool_T, wobj_T)
        for k, (s, e) in enumerate(pos[:n_targets]):
            arg = masked[s:e]
            if arg.startswith("["):
                label = f"{instr}@{src.count(chr(10), 0, s) + 1}"
                label += "" if n_targets == 1 else (" CirPoint", " ToPoint")[k]
                rt, _ = _robtarget(src, masked, s, label, s)
                targets.append(_target(src, rt, *frames))
            elif IDENT.match(arg) and arg.lower() in declared:
                used_at.add(s)
                prev = uses.setdefault(arg.lower(), (tool, wobj, s))
                if (prev[0].lower(), prev[1].lower()) != (tool.lower(), wobj.lower()):
                    raise ProgramError(
                        src,
                        s,
                        f"robtarget {arg} is moved to with tool {tool} and {wobj} here but with "
                        f"{prev[0]} and {prev[1]} at line {src.count(chr(10), 0, prev[2]) + 1}; "
                        "give each use its own robtarget",
                    )
            else:
                raise ProgramError(
                    src,
                    s,
                    f"{instr} target {src[s:e]!r} is neither a robtarget of this module nor a "
                    "literal; expressions (Offs, RelTool, CRobT, *) cannot be compensated",
                )
    for key, rt in declared.items():
        for ref in re.finditer(rf"(?<![\w.]){re.escape(rt.name)}(?!\w)", masked, re.IGNORECASE):
            if ref.start() not in used_at and ref.start() not in decl_names:
                raise ProgramError(
                    src,
                    ref.start(),
                    f"robtarget {rt.name} is used here outside a MoveL/MoveJ/MoveC target; its "
                    "tool and work object there are unknown",
                )
        if key not in uses:
            raise ProgramError(
                src,
                rt.offset,
                f"robtarget {rt.name} is never moved to by MoveL/MoveJ/MoveC, so its tool and "
                "work object are unknown",
            )
        tool, wobj, _ = uses[key]
        tool_T, wobj_T = tools[tool.lower()], wobjs[wobj.lower()]
        assert not isinstance(tool_T, ProgramError) and not isinstance(wobj_T, ProgramError)
        targets.append(_target(src, rt, tool_T, wobj_T))
    return sorted(targets, key=lambda t: t.offset)


def _target(src: str, rt: Robtarget, T_flange_tool: Array, T_base_frame: Array) -> PoseTarget:
    p = np.array([a.number(src, "") for a in rt.trans])
    q_file = np.array([a.number(src, "") for a in rt.rot])
    cf = np.array([a.integer(src, "") for a in rt.conf])

    def render(T: Array, q_rad: Array, flags: NDArray[np.int64]) -> list[tuple[Atom, str]]:
        quat = quaternion_wxyz_from_R(T[:3, :3], q_file)
        conf = [*quarters(q_rad), branch(flags)]
        return (
            [(a, format_like(v, a, "mm")) for a, v in zip(rt.trans, T[:3, 3], strict=True)]
            + [(a, format_like(v, a, "quaternion")) for a, v in zip(rt.rot, quat, strict=True)]
            + [(a, str(int(v))) for a, v in zip(rt.conf, conf, strict=True)]
        )

    def score(cands: Array, flags: NDArray[np.int64]) -> Array:
        quarter = np.floor(np.rad2deg(cands[:, [0, 3, 5]]) / 90.0 + 1e-9)
        return 1000.0 * (_branches(flags) != cf[3]) + np.abs(quarter - cf[:3]).sum(axis=1)

    T = make_T(R_from_quaternion_wxyz(q_file), p)
    return PoseTarget(rt.name, rt.offset, T, T_base_frame, T_flange_tool, render, score)


def quarters(q_rad: Array) -> list[int]:
    """cf1, cf4, cf6: the quarter turns ``floor(q / 90 deg)`` of axes 1, 4 and 6."""
    return [int(np.floor(np.rad2deg(q_rad[k]) / 90.0 + 1e-9)) for k in (0, 3, 5)]


def _branches(flags: NDArray[np.int64]) -> NDArray[np.int64]:
    f = np.atleast_2d(flags)
    return np.asarray(4 * (f[:, 0] < 0) + 2 * (f[:, 1] < 0) + (f[:, 2] < 0), dtype=np.int64)


def branch(flags: NDArray[np.int64]) -> int:
    """cfx of the shoulder, elbow, wrist flags (3,)."""
    return int(_branches(flags)[0])


def parse_joints(src: str) -> list[JointTarget]:
    """The jointtargets ``MoveAbsJ`` moves to, declared in this module or inline, each with the
    tool of the first ``MoveAbsJ`` to it; a move to anything else is refused."""
    masked = mask(src, "!")
    tools = _declarations(src, masked)[0]
    values: dict[str, tuple[str, int, int | None]] = {}  # name, its offset, its value's '['
    for m in JOINT_DECL.finditer(masked):
        name, j = m.group(1), m.end()
        if masked.startswith("{", j):
            raise ProgramError(src, j, f"jointtarget array {name}: arrays are not supported")
        value = None  # no value written here (a VAR set at run time)
        if masked.startswith(":=", j):
            value = _after_blanks(masked, j + 2)
        values[name.lower()] = (name, m.start(1), value)
    found: dict[int, JointTarget] = {}
    for m in MOVE_ABSJ.finditer(masked):
        pos = _positional(masked, split_args(masked, m.start(1), m.end(1)))
        if len(pos) < 4:
            raise ProgramError(src, m.start(), "MoveAbsJ: expected target, speed, zone and tool")
        (s, e), (ts, te) = pos[0], pos[3]
        held = tools.get(masked[ts:te].strip().lower())
        tool = held if isinstance(held, np.ndarray) else np.eye(4)
        arg = masked[s:e]
        if arg.startswith("["):
            name, at, value = f"MoveAbsJ@{src.count(chr(10), 0, s) + 1}", s, s
        elif arg.lower() in values and values[arg.lower()][2] is not None:
            name, at, value = values[arg.lower()]
        else:
            raise ProgramError(
                src,
                s,
                f"MoveAbsJ target {src[s:e]!r} is neither a jointtarget given a value in this "
                "module nor a literal; joint targets read as nominal cannot be compensated "
                "without their values",
            )
        assert value is not None
        if at not in found:
            found[at] = _joint_target(src, masked, value, name, at, tool)
    return sorted(found.values(), key=lambda t: t.offset)


def _after_blanks(masked: str, j: int) -> int:
    while j < len(masked) and masked[j].isspace():
        j += 1
    return j


def _joint_target(
    src: str, masked: str, i: int, name: str, offset: int, T_flange_tool: Array
) -> JointTarget:
    tree, _ = parse_list(src, masked, i, f"jointtarget {name}")
    if len(tree) != 2:
        raise ProgramError(src, i, f"jointtarget {name} must have 2 parts [robax, extax]")
    robax = numbers(src, tree[0], 6, f"jointtarget {name} robax", i)
    numbers(src, tree[1], 6, f"jointtarget {name} extax", i)
    return JointTarget(name, offset, robax, "deg", T_flange_tool)
