"""CSV interchange (docs/formats.md).

JOINTS.csv has ``j1_deg..jN_deg``, POSITIONS.csv ``x_mm,y_mm,z_mm``; a validation set has
both (joints, then the measured TCP in the base frame)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from multical.measurement.errors import InputError

Array = NDArray[np.float64]
POSITION_COLUMNS = ("x_mm", "y_mm", "z_mm")


def joint_columns(n_joints: int) -> list[str]:
    return [f"j{i + 1}_deg" for i in range(n_joints)]


def _read(path: str | Path) -> tuple[list[str], list[list[str]]]:
    try:
        with open(path, newline="") as fh:
            rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    except OSError as exc:
        raise InputError("", f"cannot read {str(path)!r}: {exc.strerror}") from None
    if not rows:
        raise InputError(str(path), "is empty; expected a header row and data rows")
    return [h.strip() for h in rows[0]], rows[1:]


def _columns(path: str | Path, header: list[str], wanted: list[str]) -> list[int]:
    missing = [c for c in wanted if c not in header]
    if missing:
        raise InputError(
            str(path), f"header lacks {', '.join(missing)}; expected columns {','.join(wanted)}"
        )
    return [header.index(c) for c in wanted]


def _numbers(path: str | Path, rows: list[list[str]], idx: list[int], names: list[str]) -> Array:
    out = np.empty((len(rows), len(idx)))
    for i, row in enumerate(rows):
        for j, (col, name) in enumerate(zip(idx, names, strict=True)):
            where = f"{path} row {i + 2}, column {name}"
            if col >= len(row):
                raise InputError(where, "is missing")
            try:
                v = float(row[col])
            except ValueError:
                raise InputError(where, f"{row[col]!r} is not a number") from None
            if not math.isfinite(v):
                raise InputError(where, f"is {row[col]}; values must be finite")
            out[i, j] = v
    if len(rows) == 0:
        raise InputError(str(path), "has a header but no data rows")
    return out


def read_joints_csv(path: str | Path, n_joints: int) -> Array:
    """(n, N) joint angles in degrees from a CSV with columns ``j1_deg..jN_deg``."""
    header, rows = _read(path)
    present = [h for h in header if h.startswith("j") and h.endswith("_deg")]
    if present and len(present) != n_joints and present == joint_columns(len(present)):
        raise InputError(
            str(path), f"has {len(present)} joint columns; the robot has {n_joints} joints"
        )
    cols = joint_columns(n_joints)
    return _numbers(path, rows, _columns(path, header, cols), cols)


def read_validation_csv(path: str | Path, n_joints: int) -> tuple[Array, Array]:
    """Joints (n, N) in degrees and measured TCP (n, 3) in mm from one CSV."""
    header, rows = _read(path)
    jc = joint_columns(n_joints)
    q = _numbers(path, rows, _columns(path, header, jc), jc)
    pc = list(POSITION_COLUMNS)
    p = _numbers(path, rows, _columns(path, header, pc), pc)
    return q, p


def write_positions_csv(path: str | Path, positions_mm: Array) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(POSITION_COLUMNS)
        for x, y, z in np.asarray(positions_mm):
            w.writerow([f"{x:.6f}", f"{y:.6f}", f"{z:.6f}"])


def write_validation_csv(path: str | Path, joints_deg: Array, positions_mm: Array) -> None:
    q = np.asarray(joints_deg)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([*joint_columns(q.shape[1]), *POSITION_COLUMNS])
        for qi, pi in zip(q, np.asarray(positions_mm), strict=True):
            w.writerow([f"{v:.6f}" for v in qi] + [f"{v:.6f}" for v in pi])
