"""KUKA KRL data lists (``.dat``): E6POS / POS targets, their FDAT, TOOL_DATA and BASE_DATA.

- ``DECL E6POS XP1={X 1000.0,Y 0.0,Z 1200.0,A 0.0,B 90.0,C 0.0,S 6,T 27,E1 0.0,...}``: mm,
  and A, B, C the rotations about Z, Y, X in degrees (``R = Rz(A) Ry(B) Rx(C)``); S the branch
  (bit 0 wrist point behind axis 1, bit 1 elbow, bit 2 axis 5 negative), T the turn (bit k set:
  axis k+1 negative). S and T may be absent (then the branch nearest the previous target's).
- The tool and base of ``XP1`` are those of its ``DECL FDAT FP1={TOOL_NO t,BASE_NO b,IPO_FRAME
  #BASE,...}`` (the inline forms' naming), looked up in ``TOOL_DATA[t]={X ..,Y ..,Z ..,A ..,B
  ..,C ..}`` and ``BASE_DATA[b]`` written in the same file (copy them from ``$config.dat``);
  number 0 is the flange / the world (world = robot base, ``$ROBROOT`` null).
- Refused: a target without its FDAT, an external TCP (``IPO_FRAME #TCP``), a tool or base
  not in the file, target arrays. Other FRAMEs stay as they are.
- ``DECL E6AXIS XHOME={A1 0.0,...,A6 0.0,E1 ..}`` and ``DECL AXIS`` (deg): left as they are, or,
  with joint targets read as nominal (:func:`parse_joints`), every one, with the tool of its
  FDAT (the flange without one, or where it names a tool not in the file or an external TCP).
"""

from __future__ import annotations

import re

import numpy as np
from numpy.typing import NDArray

from multical.compensation.programs.target import JointTarget, PoseTarget
from multical.compensation.programs.text import (
    Atom,
    ProgramError,
    R_from_abc_deg,
    abc_deg_from_R,
    format_like,
    mask,
)
from multical.kinematics.transforms import make_T

Array = NDArray[np.float64]

DECL = re.compile(
    r"\bDECL\s+(?:GLOBAL\s+)?(E6POS|POS|FDAT)\s+(\w+)\s*(\[[^\]]*\])?\s*(=)?", re.IGNORECASE
)
AXIS_DECL = re.compile(r"\bDECL\s+(?:GLOBAL\s+)?(E6AXIS|AXIS)\s+(\w+)\s*(\[[^\]]*\])?\s*(=)?", re.I)
FRAME_DATA = re.compile(r"(?<!\w)(TOOL_DATA|BASE_DATA)\s*\[\s*(\d+)\s*\]\s*=", re.IGNORECASE)
CART = ("X", "Y", "Z", "A", "B", "C")
AXES = ("A1", "A2", "A3", "A4", "A5", "A6")
Fdats = dict[str, tuple[int, dict[str, Atom]]]
Frames = dict[tuple[str, int], Array]


def _struct(src: str, masked: str, i: int, what: str) -> tuple[dict[str, Atom], int]:
    """``{KEY value, KEY value}`` from ``masked[i] == '{'`` (nested values kept whole)."""
    while i < len(masked) and masked[i].isspace():
        i += 1
    if i >= len(masked) or masked[i] != "{":
        raise ProgramError(src, min(i, len(src) - 1), f"{what}: expected '{{'")
    out: dict[str, Atom] = {}
    depth, s, j = 0, i + 1, i + 1
    while True:
        if j >= len(masked):
            raise ProgramError(src, i, f"{what}: '{{' is never closed")
        c = masked[j]
        if c == "{":
            depth += 1
        elif c == "}" and depth > 0:
            depth -= 1
        elif (c == "," or c == "}") and depth == 0:
            item = masked[s:j]
            m = re.match(r"\s*(\w+(?:\[\])?)\s+(\S(?:.*\S)?)\s*$", item, re.DOTALL)
            if not m:
                raise ProgramError(src, s, f"{what}: {src[s:j].strip()!r} is not 'NAME value'")
            key = m.group(1).upper()
            if key in out:
                raise ProgramError(src, s + m.start(1), f"{what}: {key} is given twice")
            out[key] = Atom(s + m.start(2), s + m.end(2), src[s + m.start(2) : s + m.end(2)])
            s = j + 1
            if c == "}":
                return out, j + 1
        j += 1


def _frame(src: str, fields: dict[str, Atom], what: str, at: int) -> Array:
    missing = [k for k in CART if k not in fields]
    if missing:
        raise ProgramError(src, at, f"{what} lacks {', '.join(missing)}")
    v = [fields[k].number(src, f"{what} {k}") for k in CART]
    return make_T(R_from_abc_deg(np.array(v[3:])), np.array(v[:3]))


def _status(src: str, atom: Atom, what: str) -> int:
    t = atom.text.strip()
    m = re.fullmatch(r"'B([01]+)'", t, re.IGNORECASE)
    return int(m.group(1), 2) if m else atom.integer(src, what)


def _status_like(value: int, atom: Atom) -> str:
    m = re.fullmatch(r"'(B)([01]+)'", atom.text.strip(), re.IGNORECASE)
    if m:
        return f"'{m.group(1)}{value:0{len(m.group(2))}b}'"
    return str(value)


def _declarations(
    src: str, masked: str
) -> tuple[Frames, Fdats, list[tuple[str, int, dict[str, Atom]]]]:
    """The file's TOOL_DATA / BASE_DATA, its FDATs by upper-case name, its E6POS / POS."""
    frames: Frames = {}
    for m in FRAME_DATA.finditer(masked):
        kind, k = m.group(1).upper(), int(m.group(2))
        fields, _ = _struct(src, masked, m.end(), f"{kind}[{k}]")
        frames[(kind, k)] = _frame(src, fields, f"{kind}[{k}]", m.start())
    poses: list[tuple[str, int, dict[str, Atom]]] = []
    fdats: Fdats = {}
    for m in DECL.finditer(masked):
        kind, name = m.group(1).upper(), m.group(2)
        if m.group(3):
            raise ProgramError(src, m.start(3), f"{kind} array {name}: arrays are not supported")
        if not m.group(4):
            if kind != "FDAT":
                raise ProgramError(src, m.end(), f"{kind} {name} has no value ('=' missing)")
            continue
        fields, _ = _struct(src, masked, m.end(), f"{kind} {name}")
        if kind == "FDAT":
            fdats[name.upper()] = (m.start(2), fields)
        else:
            poses.append((name, m.start(2), fields))
    return frames, fdats, poses


def parse(src: str) -> list[PoseTarget]:
    masked = mask(src, ";")
    frames, fdats, poses = _declarations(src, masked)
    targets = []
    for name, offset, fields in poses:
        fname = "F" + name[1:] if name.upper().startswith("X") else None
        if fname is None or fname.upper() not in fdats:
            raise ProgramError(
                src,
                offset,
                f"E6POS {name} has no FDAT {fname or 'F...'} naming its tool and base; "
                "compensation needs them",
            )
        foff, fd = fdats[fname.upper()]
        ipo = fd.get("IPO_FRAME")
        if ipo is not None and ipo.text.strip().upper() != "#BASE":
            raise ProgramError(
                src, ipo.start, f"FDAT {fname}: IPO_FRAME {ipo.text} (external TCP) is refused"
            )
        tb = []
        for key, kind in (("TOOL_NO", "TOOL_DATA"), ("BASE_NO", "BASE_DATA")):
            if key not in fd:
                raise ProgramError(src, foff, f"FDAT {fname} lacks {key}")
            k = fd[key].integer(src, f"FDAT {fname} {key}")
            if k == 0:
                tb.append(np.eye(4))
            elif (kind, k) in frames:
                tb.append(frames[(kind, k)])
            else:
                raise ProgramError(
                    src,
                    fd[key].start,
                    f"{kind}[{k}] (FDAT {fname} {key}) is not in this file; copy its line "
                    "from $config.dat",
                )
        targets.append(_target(src, name, offset, fields, tb[0], tb[1]))
    return targets


def _target(
    src: str, name: str, offset: int, fields: dict[str, Atom], tool: Array, base: Array
) -> PoseTarget:
    T = _frame(src, fields, f"E6POS {name}", offset)
    abc_file = np.array([fields[k].number(src, "") for k in ("A", "B", "C")])
    s_atom, t_atom = fields.get("S"), fields.get("T")
    s_val = None if s_atom is None else _status(src, s_atom, f"E6POS {name} S")
    t_val = None if t_atom is None else _status(src, t_atom, f"E6POS {name} T")

    def render(Tn: Array, q_rad: Array, flags: NDArray[np.int64]) -> list[tuple[Atom, str]]:
        abc = abc_deg_from_R(Tn[:3, :3], abc_file)
        values = [*Tn[:3, 3], *abc]
        out = [
            (fields[k], format_like(v, fields[k], "mm" if k in "XYZ" else "deg"))
            for k, v in zip(CART, values, strict=True)
        ]
        if s_atom is not None:
            out.append((s_atom, _status_like(status(flags), s_atom)))
        if t_atom is not None:
            out.append((t_atom, _status_like(turn(q_rad), t_atom)))
        return out

    def score(cands: Array, flags: NDArray[np.int64]) -> Array:
        sc = np.zeros(len(cands))
        if s_val is not None:
            s = np.array([status(f) for f in flags])
            sc += 1000.0 * np.array([bin(int(v) ^ (s_val & 7)).count("1") for v in s])
        if t_val is not None:
            t = np.array([turn(q) for q in cands])
            sc += np.array([bin(int(v) ^ (t_val & 63)).count("1") for v in t])
        return sc

    has_config = s_atom is not None or t_atom is not None
    return PoseTarget(name, offset, T, base, tool, render, score if has_config else None)


def status(flags: NDArray[np.int64]) -> int:
    """S of the shoulder, elbow, wrist flags (3,)."""
    return int(1 * (flags[0] < 0) + 2 * (flags[1] < 0) + 4 * (flags[2] < 0))


def turn(q_rad: Array) -> int:
    """T: bit k set where axis k+1 is negative."""
    return int(sum(1 << k for k in range(6) if q_rad[k] < 0))


def parse_joints(src: str) -> list[JointTarget]:
    """Every E6AXIS / AXIS with a value, with its FDAT's tool (module doc)."""
    masked = mask(src, ";")
    frames, fdats, _ = _declarations(src, masked)
    out = []
    for m in AXIS_DECL.finditer(masked):
        kind, name = m.group(1).upper(), m.group(2)
        if m.group(3):
            raise ProgramError(src, m.start(3), f"{kind} array {name}: arrays are not supported")
        if not m.group(4):
            continue  # no value written: nothing to compensate
        fields, _ = _struct(src, masked, m.end(), f"{kind} {name}")
        missing = [k for k in AXES if k not in fields]
        if missing:
            raise ProgramError(src, m.start(2), f"{kind} {name} lacks {', '.join(missing)}")
        atoms = [fields[k] for k in AXES]
        for k, a in zip(AXES, atoms, strict=True):
            a.number(src, f"{kind} {name} {k}")
        fdat = fdats.get("F" + name[1:].upper()) if name.upper().startswith("X") else None
        tool = _joint_tool(src, fdat, frames)
        out.append(JointTarget(name, m.start(2), atoms, "deg", tool))
    return out


def _joint_tool(src: str, fdat: tuple[int, dict[str, Atom]] | None, frames: Frames) -> Array:
    """The tool of a joint target's FDAT: its TOOL_DATA when in the file and the robot holds it
    (IPO_FRAME #BASE), else the flange (the joints do not depend on it)."""
    if fdat is None:
        return np.eye(4)
    fd = fdat[1]
    ipo, no = fd.get("IPO_FRAME"), fd.get("TOOL_NO")
    if no is None or (ipo is not None and ipo.text.strip().upper() != "#BASE"):
        return np.eye(4)
    return frames.get(("TOOL_DATA", no.integer(src, "FDAT TOOL_NO")), np.eye(4))
