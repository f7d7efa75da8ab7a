"""Import a DH table (standard or modified/Craig) into the Hayati MDH model.

CSV header (mm, degrees; one row per joint, in order from the base):

- ``--convention standard`` (distal): ``theta_deg,d_mm,a_mm,alpha_deg`` with
  ``T_{i-1,i} = Rz(theta_i + q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``;
- ``--convention modified`` (proximal, Craig): ``alpha_deg,a_mm,theta_deg,d_mm`` where row i
  holds ``alpha_{i-1}, a_{i-1}`` and ``T_{i-1,i} = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i +
  q_i) Tz(d_i)``; the flange is frame N.

Optional columns: ``lower_deg,upper_deg`` (joint limits, in the table's joint coordinate) and
``speed_deg_s``. The table's chain is turned into joint axes and rebuilt on them
(:mod:`multical.robots.axes`), so a DH table and a URDF of the same robot give the same MDH
rows (with beta on near-parallel axes, the base and flange frames where needed) and the MDH
joint value is the table's.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from multical.kinematics.transforms import make_T, rot_x, rot_z
from multical.robots.axes import AxisChain, mdh_from_axes, snap_identity
from multical.robots.errors import DHError
from multical.robots.model import MAX_ANGLE_DEG, MAX_LENGTH_MM, MAX_SPEED_DEG_S, Robot

Array = NDArray[np.float64]

COLUMNS = {
    "standard": ("theta_deg", "d_mm", "a_mm", "alpha_deg"),
    "modified": ("alpha_deg", "a_mm", "theta_deg", "d_mm"),
}


def _bound(column: str) -> float:
    """The largest magnitude a column's numbers may have (``multical.robots.model``)."""
    if column.endswith("_deg_s"):
        return MAX_SPEED_DEG_S
    return MAX_LENGTH_MM if column.endswith("_mm") else MAX_ANGLE_DEG


def _table(text: str, convention: str) -> list[dict[str, float]]:
    if convention not in COLUMNS:
        raise DHError(f"--convention {convention!r}: expected standard or modified")
    reader = csv.DictReader(io.StringIO(text))
    need = COLUMNS[convention]
    missing = [c for c in need if c not in (reader.fieldnames or [])]
    if missing:
        raise DHError(f"DH table: missing column(s) {', '.join(missing)}; need {','.join(need)}")
    rows = []
    for i, row in enumerate(reader):
        parsed = {}
        for key, value in row.items():
            if key is None or value in (None, ""):
                continue
            try:
                parsed[key] = float(value)
            except ValueError:
                raise DHError(f"DH table row {i + 1}, {key}: {value!r} is not a number") from None
            bound = _bound(key)
            if not (math.isfinite(parsed[key]) and abs(parsed[key]) <= bound):
                raise DHError(
                    f"DH table row {i + 1} (joint {i + 1}), {key}: {value!r}; give a finite "
                    f"number within +-{bound:g}"
                )
        rows.append(parsed)
    if not rows:
        raise DHError("DH table: no rows")
    return rows


def _standard_T(row: dict[str, float]) -> Array:
    """``Rz(theta) Tz(d) Tx(a) Rx(alpha)`` of a standard DH row, mm."""
    th, al = np.deg2rad(row["theta_deg"]), np.deg2rad(row["alpha_deg"])
    return make_T(rot_z(th), [0.0, 0.0, row["d_mm"]]) @ make_T(rot_x(al), [row["a_mm"], 0.0, 0.0])


def dh_axes(rows: list[dict[str, float]], convention: str) -> AxisChain:
    """Joint axes at q = 0 of a DH table (rows in mm/degrees, see module doc)."""
    T = np.eye(4)
    points, dirs = [], []
    for row in rows:
        if convention == "modified":
            T = T @ make_T(rot_x(np.deg2rad(row["alpha_deg"])), [row["a_mm"], 0.0, 0.0])
        points.append(T[:3, 3].copy())
        dirs.append(T[:3, 2].copy())
        if convention == "modified":
            T = T @ make_T(rot_z(np.deg2rad(row["theta_deg"])), [0.0, 0.0, row["d_mm"]])
        else:
            T = T @ _standard_T(row)
    return AxisChain(np.array(points), np.array(dirs), T)


def robot_from_dh(text: str, convention: str, name: str = "robot", source: str = "") -> Robot:
    """The Robot of a DH table in CSV (module doc)."""
    return robot_from_dh_rows(_table(text, convention), convention, name, source)


def robot_from_dh_rows(
    rows: list[dict[str, float]], convention: str, name: str = "robot", source: str = ""
) -> Robot:
    """The Robot of DH rows (dicts with the module doc's columns, mm / degrees)."""
    model = mdh_from_axes(dh_axes(rows, convention))
    N = len(rows)
    if all("lower_deg" in r and "upper_deg" in r for r in rows):
        limits = np.deg2rad([[r["lower_deg"], r["upper_deg"]] for r in rows])
    else:
        limits = np.tile([-2 * np.pi, 2 * np.pi], (N, 1))
    speeds = None
    if all("speed_deg_s" in r for r in rows):
        speeds = np.deg2rad([r["speed_deg_s"] for r in rows])
    return Robot(
        name,
        model.mdh,
        limits,
        speed_limits_rad_s=speeds,
        T_base_frame0=snap_identity(model.T_base_frame0),
        T_frameN_flange=snap_identity(model.T_frameN_flange),
        source=source or f"{convention} DH table",
    )


def load_dh(path: str | Path, convention: str) -> Robot:
    p = Path(path)
    return robot_from_dh(p.read_text(), convention, p.stem, f"{convention} DH table {p.name}")
