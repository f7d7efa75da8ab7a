"""What the three program parsers share: source positions, values with their spans, number
formatting that keeps a file's style, and the rotation forms the controllers use.

Every value keeps its ``[start, end)`` character span in the program text, so a rewrite
replaces exactly those characters and leaves every other byte (comments, spacing, line
endings) as it was.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from multical.measurement.errors import InputError

Array = NDArray[np.float64]

MIN_DECIMALS = {"mm": 6, "m": 9, "deg": 9, "rad": 9, "joint_rad": 10, "quaternion": 10}
"""Decimals written at least, per unit: a file's own count is kept when it has more. Rounding
to these moves a tool point by < 1e-6 mm (mm, m), and a rotation by < 1e-9 rad; a joint in
rad is rounded to 5e-11 rad, which moves a tool point 2 m from its axis by 1e-7 mm (six of
them by less than 1e-6 mm)."""


def position(text: str, offset: int) -> tuple[int, int]:
    """1-based (line, column) of a character offset."""
    line = text.count("\n", 0, offset) + 1
    return line, offset - (text.rfind("\n", 0, offset) + 1) + 1


class ProgramError(InputError):
    """A program that cannot be compensated; the message starts with ``line L, column C``."""

    def __init__(self, text: str, offset: int, message: str) -> None:
        self.line, self.column = position(text, offset)
        super().__init__(f"line {self.line}, column {self.column}", message)


@dataclass(frozen=True)
class Atom:
    """One value as written: ``text[start:end]``."""

    start: int
    end: int
    text: str

    def number(self, source: str, what: str) -> float:
        try:
            value = float(self.text)
        except ValueError:
            raise ProgramError(
                source, self.start, f"{what} {self.text!r} is not a number"
            ) from None
        if not math.isfinite(value):  # 1e999 reads as inf: no pose, no joint
            raise ProgramError(source, self.start, f"{what} {self.text!r} is not a finite number")
        return value

    def integer(self, source: str, what: str) -> int:
        v = self.number(source, what)
        if v != round(v):
            raise ProgramError(source, self.start, f"{what} {self.text!r} is not an integer")
        return round(v)


def mask(text: str, comment: str) -> str:
    """The text with comments (``comment`` to the end of the line) and the insides of
    double-quoted strings blanked, same length: searches then never match inside them."""
    out = list(text)
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c == '"':
            j = text.find('"', i + 1)
            j = n if j < 0 else j
            for k in range(i + 1, j):
                if out[k] != "\n":
                    out[k] = " "
            i = j + 1
        elif text.startswith(comment, i):
            j = text.find("\n", i)
            j = n if j < 0 else j
            for k in range(i, j):
                out[k] = " "
            i = j
        else:
            i += 1
    return "".join(out)


Node = list["Node | Atom"] | Atom


def parse_list(src: str, masked: str, i: int, what: str) -> tuple[list[Node], int]:
    """A bracketed list ``[a, [b, c], ...]`` starting at ``masked[i] == '['``; returns the tree
    of atoms and the offset after the closing bracket."""
    if i >= len(masked) or masked[i] != "[":
        raise ProgramError(src, min(i, len(src) - 1), f"{what}: expected '['")
    items: list[Node] = []
    j = i + 1
    while True:
        while j < len(masked) and masked[j].isspace():
            j += 1
        if j >= len(masked):
            raise ProgramError(src, i, f"{what}: '[' is never closed")
        if masked[j] == "[":
            sub, j = parse_list(src, masked, j, what)
            items.append(sub)
        elif masked[j] == "]" and not items:
            return items, j + 1
        else:
            m = re.compile(r"[^,\]\[]*").match(masked, j)
            assert m is not None
            raw = m.group(0)
            stripped = raw.rstrip()
            if not stripped:
                raise ProgramError(src, j, f"{what}: a value is missing")
            items.append(Atom(j, j + len(stripped), src[j : j + len(stripped)]))
            j = m.end()
        while j < len(masked) and masked[j].isspace():
            j += 1
        if j >= len(masked):
            raise ProgramError(src, i, f"{what}: '[' is never closed")
        if masked[j] == ",":
            j += 1
        elif masked[j] == "]":
            return items, j + 1
        else:
            raise ProgramError(src, j, f"{what}: expected ',' or ']', found {src[j]!r}")


def split_args(masked: str, start: int, end: int) -> list[tuple[int, int]]:
    """The top-level comma-separated arguments of ``masked[start:end]``, as spans with the
    surrounding blanks cut (empty spans for empty arguments)."""
    spans, depth, s = [], 0, start
    for j in range(start, end):
        c = masked[j]
        if c in "[(":
            depth += 1
        elif c in "])":
            depth -= 1
        elif c == "," and depth == 0:
            spans.append((s, j))
            s = j + 1
    spans.append((s, end))
    out = []
    for s, e in spans:
        seg = masked[s:e]
        lead = len(seg) - len(seg.lstrip())
        out.append((s + lead, max(s + lead, s + len(seg.rstrip()))))
    return out


def numbers(src: str, node: Node, count: int, what: str, at: int) -> list[Atom]:
    """``node`` as a flat list of ``count`` atoms (each checked to be a number)."""
    if isinstance(node, Atom) or len(node) != count or any(not isinstance(a, Atom) for a in node):
        first = node if isinstance(node, Atom) else next(_atoms(node), None)
        start = at if first is None else first.start
        raise ProgramError(src, start, f"{what} must be a list of {count} numbers")
    atoms = [a for a in node if isinstance(a, Atom)]
    for k, a in enumerate(atoms):
        a.number(src, f"{what}[{k + 1}]")
    return atoms


def _atoms(node: Node) -> Iterator[Atom]:
    """The atoms of a tree, in text order."""
    if isinstance(node, Atom):
        yield node
        return
    for sub in node:
        yield from _atoms(sub)


def decimals(literal: str) -> int:
    """Digits after the decimal point of a literal (0 without one)."""
    m = re.fullmatch(r"[+-]?\d*\.(\d*)(?:[eE][+-]?\d+)?", literal.strip())
    return len(m.group(1)) if m else 0


def format_like(value: float, original: Atom, unit: str) -> str:
    """``value`` with the original's decimals, at least ``MIN_DECIMALS[unit]``; an explicit
    ``+`` sign is kept; never ``-0.0``."""
    d = max(decimals(original.text), MIN_DECIMALS[unit])
    s = f"{value:.{d}f}"
    if float(s) == 0.0:
        s = s.lstrip("-")
    if original.text.strip().startswith("+") and not s.startswith("-"):
        s = "+" + s
    return s


def format_int_like(value: int, original: Atom) -> str:
    return str(value)


# ---- rotations --------------------------------------------------------------------------


def R_from_quaternion_wxyz(q: Array) -> Array:
    """Rotation of a unit quaternion ``(w, x, y, z)`` (ABB's q1..q4)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternion_wxyz_from_R(R: Array, like: Array) -> Array:
    """Unit quaternion ``(w, x, y, z)`` of R, of the sign nearest ``like`` (the file's own)."""
    m = np.asarray(R, dtype=float)
    K = np.array(
        [
            [m[0, 0] - m[1, 1] - m[2, 2], m[1, 0] + m[0, 1], m[2, 0] + m[0, 2], m[2, 1] - m[1, 2]],
            [m[1, 0] + m[0, 1], m[1, 1] - m[0, 0] - m[2, 2], m[2, 1] + m[1, 2], m[0, 2] - m[2, 0]],
            [m[2, 0] + m[0, 2], m[2, 1] + m[1, 2], m[2, 2] - m[0, 0] - m[1, 1], m[1, 0] - m[0, 1]],
            [m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1], m[0, 0] + m[1, 1] + m[2, 2]],
        ]
    )
    _, vecs = np.linalg.eigh(K / 3.0)
    x, y, z, w = vecs[:, -1]  # Bar-Itzhack: the eigenvector of the largest eigenvalue
    q = np.array([w, x, y, z])
    return -q if np.dot(q, like) < 0 else q


def R_from_abc_deg(abc_deg: Array) -> Array:
    """KUKA's A, B, C: ``Rz(A) Ry(B) Rx(C)``, degrees."""
    from multical.kinematics.transforms import from_rpy_rad

    a, b, c = np.deg2rad(np.asarray(abc_deg, dtype=float))
    return np.asarray(from_rpy_rad(np.array([c, b, a])))


def abc_deg_from_R(R: Array, like_deg: Array) -> Array:
    """A, B, C (deg) of R, each whole turns nearest the file's own angles ``like_deg``."""
    from multical.export.urdf import rpy_from_R

    roll, pitch, yaw = np.rad2deg(rpy_from_R(np.asarray(R, dtype=float)))
    abc = np.array([yaw, pitch, roll])
    like = np.asarray(like_deg, dtype=float)
    return abc + 360.0 * np.round((like - abc) / 360.0)


def rotvec_nearest(R: Array, like_rad: Array) -> Array:
    """Rotation vector (rad) of R: of its two forms (angle t about u, or t - 2 pi about u) the
    one nearest the file's own ``like_rad``."""
    from multical.kinematics.transforms import log_so3

    r = np.asarray(log_so3(np.asarray(R, dtype=float)), dtype=float)
    t = float(np.linalg.norm(r))
    if t < 1e-12:
        return r
    other = r * (1.0 - 2.0 * np.pi / t)
    like = np.asarray(like_rad, dtype=float)
    return other if np.linalg.norm(other - like) < np.linalg.norm(r - like) else r
