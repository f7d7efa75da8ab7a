"""The calibrated model as a parameter set (``multical.parameters/1``), JSON or YAML.

What a controller or another tool needs to use the calibration, and nothing of the solve:
the calibrated flange MDH rows (mm, deg, beta included), the TCP rows (rod folded in), the
rod, the device pose, the identified errors with their one-sigma standard errors, and the
non-geometric model when one was identified (joint stiffnesses, rod sag coefficient).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np

from multical.identify.result import CalibrationResult
from multical.kinematics.mdh import mdh_to_rows

PARAMETERS_FORMAT = "multical.parameters/1"
ParameterFormat = Literal["json", "yaml"]


def parameter_set(result: CalibrationResult) -> dict[str, Any]:
    """The ``multical.parameters/1`` document of a result (plain JSON types, mm and deg)."""
    doc = result.to_dict()
    return {
        "format": PARAMETERS_FORMAT,
        "robot": {
            "model": result.robot.model,
            "mdh": mdh_to_rows(result.robot.mdh),
            "tcp_mdh": mdh_to_rows(result.tcp_mdh),
            "joint_limits_deg": np.rad2deg(result.robot.joint_limits_rad).tolist(),
        },
        "nominal_mdh": mdh_to_rows(result.nominal.mdh),
        "rod": doc["rod"],
        "T_base_W": doc["T_base_W"],
        "errors": doc["errors"],
        "compliance": doc.get("compliance"),
        "residuals": doc["residuals"],
    }


def write_parameters(path: str | Path, result: CalibrationResult, fmt: ParameterFormat) -> None:
    """Write the parameter set as ``json`` or ``yaml``."""
    doc = parameter_set(result)
    if fmt == "json":
        import json

        Path(path).write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    elif fmt == "yaml":
        import yaml

        Path(path).write_text(yaml.safe_dump(doc, sort_keys=False))
    else:
        raise ValueError(f"fmt is {fmt!r}; expected 'json' or 'yaml'")
