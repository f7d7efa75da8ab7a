"""MultiCal: onsite kinematic calibration of robot manipulators with an in-contact device.

Public API::

    import multical
    session = multical.load_session("session.json")     # multical.session/1
    result = multical.calibrate(session)                # CalibrationResult
    xyz_mm = result.predict(joints_deg)                 # (n, 3) TCP in the base frame
    result.save("result.json")                          # multical.result/1
    result = multical.load_result("result.json")
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from multical.identify import CalibrationResult, NoiseModel, calibrate, load_result
    from multical.measurement import InputError, Session, SessionError, load_session
    from multical.robots import Robot, Rod, preset, staubli_tx90

__version__ = "0.1.0"

# The public names are imported on first use (PEP 562), not with the package: importing any
# multical module imports this file first, and `multical --help` must not pay for numpy and
# SciPy (docs/benchmarks.md, CLI start-up). `multical.calibrate` etc. behave as before.
_PUBLIC = {
    "CalibrationResult": "multical.identify",
    "NoiseModel": "multical.identify",
    "calibrate": "multical.identify",
    "load_result": "multical.identify",
    "InputError": "multical.measurement",
    "Session": "multical.measurement",
    "SessionError": "multical.measurement",
    "load_session": "multical.measurement",
    "Robot": "multical.robots",
    "Rod": "multical.robots",
    "preset": "multical.robots",
    "staubli_tx90": "multical.robots",
}


def __getattr__(name: str) -> Any:
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'multical' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups are plain attribute reads
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_PUBLIC])


__all__ = [
    "CalibrationResult",
    "InputError",
    "NoiseModel",
    "Robot",
    "Rod",
    "Session",
    "SessionError",
    "__version__",
    "calibrate",
    "load_result",
    "load_session",
    "preset",
    "staubli_tx90",
]
