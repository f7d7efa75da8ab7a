"""The ``multical.robot/1`` robot description file (docs/formats.md) and robot references.

A robot reference, as a CLI option (``--robot``) or a session's ``robot.file``, is a preset
name (``ur5e``, an alias such as ``tx90``) or the path of a robot file (``.json``) or a URDF
(``.urdf``, imported with its default base and flange).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from multical.kinematics.mdh import mdh_from_rows, mdh_to_rows
from multical.robots.errors import RobotFileError
from multical.robots.model import Robot
from multical.robots.presets import ALIASES, PRESETS, preset
from multical.robots.urdf_import import load_urdf

Array = NDArray[np.float64]

FORMAT = "multical.robot/1"


def robot_to_dict(robot: Robot) -> dict[str, Any]:
    """The robot file of a Robot (mm, degrees)."""
    doc: dict[str, Any] = {
        "format": FORMAT,
        "name": robot.model,
        "source": robot.source,
        "mdh": mdh_to_rows(robot.mdh),
        "joint_limits_deg": np.rad2deg(robot.joint_limits_rad).tolist(),
    }
    if robot.speed_limits_rad_s is not None:
        doc["speed_limits_deg_s"] = np.rad2deg(robot.speed_limits_rad_s).tolist()
    if robot.reach_mm is not None:
        doc["reach_mm"] = robot.reach_mm
    if robot.link_lengths_mm:
        doc["link_lengths_mm"] = list(robot.link_lengths_mm)
    if robot.capsule_radii_mm is not None:
        doc["capsule_radii_mm"] = list(robot.capsule_radii_mm)
    for key in ("T_base_frame0", "T_frameN_flange"):
        T = getattr(robot, key)
        if T is not None:
            doc[f"{key}_mm"] = np.asarray(T).tolist()
    return doc


def _matrix(doc: dict[str, Any], key: str) -> Array | None:
    if key not in doc:
        return None
    try:
        T = np.array(doc[key], dtype=float)
    except (TypeError, ValueError):
        raise RobotFileError(key, "expected a 4 x 4 list of numbers (mm)") from None
    if T.shape != (4, 4):
        raise RobotFileError(key, f"has shape {T.shape}; expected 4 x 4 (mm)")
    return T


def _rows(doc: dict[str, Any]) -> Array:
    rows = doc.get("mdh")
    if not isinstance(rows, list) or not rows:
        raise RobotFileError("mdh", "expected a non-empty list of MDH rows")
    for i, row in enumerate(rows):
        for key in ("theta_deg", "d_mm", "a_mm", "alpha_deg"):
            if not isinstance(row, dict) or not isinstance(row.get(key), int | float):
                raise RobotFileError(f"mdh[{i}].{key}", "is missing or not a number")
    return mdh_from_rows(rows)


def robot_from_dict(doc: Any) -> Robot:
    """Validate a robot file document and build the Robot."""
    if not isinstance(doc, dict):
        raise RobotFileError("robot file", "expected a JSON object")
    if doc.get("format") != FORMAT:
        raise RobotFileError("format", f"is {doc.get('format')!r}; expected {FORMAT!r}")
    mdh = _rows(doc)
    N = len(mdh)
    try:
        limits = np.deg2rad(np.array(doc.get("joint_limits_deg"), dtype=float))
        if limits.shape != (N, 2):
            raise ValueError
    except (TypeError, ValueError):
        raise RobotFileError("joint_limits_deg", f"expected {N} [lower, upper] pairs") from None
    speeds = doc.get("speed_limits_deg_s")
    capsules = doc.get("capsule_radii_mm")
    if capsules is not None and not (
        isinstance(capsules, list)
        and len(capsules) == 4
        and all(isinstance(v, int | float) and v > 0 for v in capsules)
    ):
        raise RobotFileError(
            "capsule_radii_mm", "expected 4 positive radii in mm: upper arm, forearm, wrist, base"
        )
    try:
        return Robot(
            str(doc.get("name", "robot")),
            mdh,
            limits,
            tuple(float(v) for v in doc.get("link_lengths_mm", ())),
            speed_limits_rad_s=None if speeds is None else np.deg2rad(np.array(speeds, float)),
            reach_mm=None if doc.get("reach_mm") is None else float(doc["reach_mm"]),
            T_base_frame0=_matrix(doc, "T_base_frame0_mm"),
            T_frameN_flange=_matrix(doc, "T_frameN_flange_mm"),
            source=str(doc.get("source", "")),
            capsule_radii_mm=None if capsules is None else tuple(float(v) for v in capsules),  # type: ignore[arg-type]
        )
    except ValueError as exc:
        raise RobotFileError("robot file", str(exc)) from None


def write_robot(path: str | Path, robot: Robot) -> None:
    Path(path).write_text(json.dumps(robot_to_dict(robot), indent=2) + "\n")


def read_robot(path: str | Path) -> Robot:
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise RobotFileError(str(p), f"is not JSON ({exc})") from None
    return robot_from_dict(doc)


def load_robot(ref: str | Path, base_dir: str | Path | None = None) -> Robot:
    """A preset (by name or alias) or a robot file / URDF path (relative to ``base_dir``)."""
    key = ALIASES.get(str(ref), str(ref))
    if key in PRESETS:
        return preset(key)
    p = Path(ref)
    if base_dir is not None and not p.is_absolute():
        p = Path(base_dir) / p
    if not p.exists():
        raise RobotFileError(
            "robot",
            f"{str(ref)!r} is neither a preset ({', '.join(sorted(PRESETS))}) nor an existing "
            "robot file (.json) or URDF",
        )
    if p.suffix.lower() == ".urdf":
        return load_urdf(p)
    return read_robot(p)
