"""Universal Robots scripts: pose targets of ``movel``, ``movej``, ``movep``, ``movec``.

- A pose ``p[x, y, z, rx, ry, rz]`` is in metres and a rotation vector (axis times angle, rad),
  in the robot base frame; written inline in a move or assigned once to a variable
  (``name = p[...]``, ``global name = p[...]``) that moves use.
- The tool is the ``set_tcp(p[...])`` last written above the move in the text (the script's
  order; a script that changes the TCP inside functions or branches needs its poses split).
  No ``set_tcp`` above: the installation's TCP, unknown here, so refused.
- Refused also: a target that is an expression (``pose_trans(...)``, ``get_inverse_kin``), a
  pose variable assigned twice, used anywhere outside a move target, or moved to with two
  TCPs. URScript has no configuration data, so the branch nearest the joints before the move
  is taken, as the controller does: those of a joint move just before it, else of the
  previous pose.
- Joint lists ``[q1, ..., q6]`` (rad) written inline as a move target or assigned to a
  variable (``home = [...]``) that a move targets: left as they are, or, with joint targets
  read as nominal (:func:`parse_joints`), every one, with the ``set_tcp`` above its (first)
  move (the flange without one).
"""

from __future__ import annotations

import re

import numpy as np
from numpy.typing import NDArray

from multical.compensation.programs.target import JointTarget, PoseTarget
from multical.compensation.programs.text import (
    Atom,
    ProgramError,
    format_like,
    mask,
    numbers,
    parse_list,
    rotvec_nearest,
    split_args,
)
from multical.kinematics.transforms import exp_so3, make_T

Array = NDArray[np.float64]

ASSIGN = re.compile(r"^[ \t]*(?:(?:global|local)\s+)?([A-Za-z_]\w*)\s*=\s*(p?)\[", re.MULTILINE)
SET_TCP = re.compile(r"(?<![\w.])set_tcp\s*\(", re.IGNORECASE)
MOVE = re.compile(r"(?<![\w.])(movel|movej|movep|movec)\s*\(")
IDENT = re.compile(r"^[A-Za-z_]\w*$")


def _pose(src: str, masked: str, i: int, what: str) -> tuple[list[Atom], Array]:
    """A pose literal ``p[...]`` starting at ``masked[i] == 'p'``."""
    tree, _ = parse_list(src, masked, i + 1, what)
    atoms = numbers(src, tree, 6, what, i)
    v = np.array([a.number(src, what) for a in atoms])
    return atoms, make_T(np.asarray(exp_so3(v[3:])), 1000.0 * v[:3])


def _close(src: str, masked: str, i: int, what: str) -> int:
    """Offset of the ')' matching ``masked[i] == '('``."""
    depth = 0
    for j in range(i, len(masked)):
        if masked[j] in "([":
            depth += 1
        elif masked[j] in ")]":
            depth -= 1
            if depth == 0:
                return j
    raise ProgramError(src, i, f"{what}: '(' is never closed")


def parse(src: str) -> list[PoseTarget]:
    masked = mask(src, "#")
    poses: dict[str, tuple[int, list[Atom], Array]] = {}
    joints: dict[str, Array | None] = {}
    decl_at: set[int] = set()
    for m in ASSIGN.finditer(masked):
        name = m.group(1)
        decl_at.add(m.start(1))
        if not m.group(2):
            joints[name] = _joints(src, masked, m.end() - 1)
            continue
        if name in poses:
            raise ProgramError(
                src, m.start(1), f"pose {name} is assigned twice; give each pose its own name"
            )
        atoms, T = _pose(src, masked, m.end() - 2, f"pose {name}")
        poses[name] = (m.start(1), atoms, T)
    tcps = _tcps(src, masked)

    def tool_at(offset: int, what: str) -> Array:
        tool = _tcp_before(tcps, offset)
        if tool is None:
            raise ProgramError(
                src,
                offset,
                f"{what}: no set_tcp(p[...]) above it; the installation's TCP is unknown here, "
                "add a set_tcp before the first move",
            )
        return tool

    targets: list[PoseTarget] = []
    used: dict[str, tuple[int, Array]] = {}
    used_at: set[int] = set()
    last_joints: Array | None = None  # of a joint move after the last pose move
    after_joints: dict[str, Array | None] = {}
    for fn, args in _moves(src, masked):
        n = len(args)
        for k, (s, e) in enumerate(args):
            arg = masked[s:e]
            line = src.count("\n", 0, s) + 1
            if arg.startswith("p["):
                atoms, T = _pose(src, masked, s, f"{fn} target")
                label = f"{fn}@{line}" + ("" if n == 1 else (" via", " to")[k])
                t = _target(label, s, atoms, T, tool_at(s, fn), last_joints)
                targets.append(t)
                last_joints = None
            elif arg.startswith("["):  # joint positions: the robot's own, left as they are
                last_joints = _joints(src, masked, s)
            elif arg in joints:
                last_joints = joints[arg]
            elif IDENT.match(arg) and arg in poses:
                used_at.add(s)
                after_joints.setdefault(arg, last_joints)
                last_joints = None
                tool = tool_at(s, f"{fn} {arg}")
                first = used.setdefault(arg, (s, tool))
                if not np.array_equal(first[1], tool):
                    raise ProgramError(
                        src,
                        s,
                        f"pose {arg} is moved to with another TCP here than at line "
                        f"{src.count(chr(10), 0, first[0]) + 1}; give each use its own pose",
                    )
            else:
                raise ProgramError(
                    src,
                    s,
                    f"{fn} target {src[s:e]!r} is neither a p[...] literal nor a pose assigned "
                    "one in this script; expressions cannot be compensated",
                )
    for name, (offset, atoms, T) in poses.items():
        for ref in re.finditer(rf"(?<![\w.]){re.escape(name)}(?!\w)", masked):
            if ref.start() not in used_at and ref.start() not in decl_at:
                raise ProgramError(
                    src,
                    ref.start(),
                    f"pose {name} is used here outside a move target; compensation cannot tell "
                    "what it means there",
                )
        if name not in used:
            raise ProgramError(src, offset, f"pose {name} is never moved to, so its TCP is unknown")
        targets.append(_target(name, offset, atoms, T, used[name][1], after_joints[name]))
    return sorted(targets, key=lambda t: t.offset)


def _tcps(src: str, masked: str) -> list[tuple[int, Array]]:
    """Every ``set_tcp(p[...])``: its offset and the tool ``T_flange_tool`` (4, 4) mm."""
    tcps = []
    for m in SET_TCP.finditer(masked):
        j = m.end()
        while masked[j].isspace():
            j += 1
        if not masked.startswith("p[", j):
            raise ProgramError(src, j, "set_tcp needs a p[...] literal to be compensated against")
        _, T = _pose(src, masked, j, "set_tcp")
        tcps.append((m.start(), T))
    return tcps


def _tcp_before(tcps: list[tuple[int, Array]], offset: int) -> Array | None:
    """The tool of the last ``set_tcp`` above ``offset`` (None: none above)."""
    before = [T for at, T in tcps if at < offset]
    return before[-1] if before else None


def _moves(src: str, masked: str) -> list[tuple[str, list[tuple[int, int]]]]:
    """Every move: its function and its target spans (two for ``movec``)."""
    out = []
    for m in MOVE.finditer(masked):
        fn = m.group(1)
        close = _close(src, masked, m.end() - 1, fn)
        args = [
            a
            for a in split_args(masked, m.end(), close)
            if not re.match(r"\w+\s*=", masked[a[0] : a[1]])
        ]
        n = 2 if fn == "movec" else 1
        if len(args) < n or any(s == e for s, e in args[:n]):
            raise ProgramError(src, m.start(), f"{fn}: a target is missing")
        out.append((fn, args[:n]))
    return out


def parse_joints(src: str) -> list[JointTarget]:
    """The joint lists moves target, inline or through a variable (module doc)."""
    masked = mask(src, "#")
    tcps = _tcps(src, masked)
    lists: dict[str, list[tuple[int, int]]] = {}  # name: its assignments' offsets and '['
    for m in ASSIGN.finditer(masked):
        if not m.group(2):
            lists.setdefault(m.group(1), []).append((m.start(1), m.end() - 1))
    found: dict[int, JointTarget] = {}
    for fn, args in _moves(src, masked):
        for s, e in args:
            arg = masked[s:e]
            if arg.startswith("["):
                values = [(f"{fn}@{src.count(chr(10), 0, s) + 1}", s, s)]
            else:
                values = [(arg, at, i) for at, i in lists.get(arg, [])]
            tool = _tcp_before(tcps, s)
            for name, at, i in values:
                if at not in found:
                    tree, _ = parse_list(src, masked, i, f"joints {name}")
                    atoms = numbers(src, tree, 6, f"joints {name}", i)
                    found[at] = JointTarget(
                        name, at, atoms, "rad", np.eye(4) if tool is None else tool
                    )
    return sorted(found.values(), key=lambda t: t.offset)


def _joints(src: str, masked: str, i: int) -> Array | None:
    """A joint list ``[q1, ..., q6]`` (rad) at ``masked[i] == '['``; None if it is not six
    numbers (then it does not seed the branch of the next pose)."""
    try:
        tree, _ = parse_list(src, masked, i, "joints")
        return np.array([a.number(src, "joints") for a in numbers(src, tree, 6, "joints", i)])
    except ProgramError:
        return None


def _target(
    name: str,
    offset: int,
    atoms: list[Atom],
    T: Array,
    tool: Array,
    previous_q_rad: Array | None,
) -> PoseTarget:
    r_file = np.array([float(a.text) for a in atoms[3:]])

    def render(Tn: Array, q_rad: Array, flags: NDArray[np.int64]) -> list[tuple[Atom, str]]:
        values = [*(Tn[:3, 3] / 1000.0), *rotvec_nearest(Tn[:3, :3], r_file)]
        units = ["m"] * 3 + ["rad"] * 3
        return [(a, format_like(v, a, u)) for a, v, u in zip(atoms, values, units, strict=True)]

    return PoseTarget(name, offset, T, np.eye(4), tool, render, None, previous_q_rad)
