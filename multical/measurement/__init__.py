"""The MultiCal measurement model and the session interchange format."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from multical.measurement.errors import InputError, SessionError

if TYPE_CHECKING:
    from multical.measurement.session import (
        FORMAT,
        SENSOR_HALF_RANGE_MM,
        Session,
        load_session,
        session_from_dict,
    )

# The session names are imported on first use (PEP 562), so that importing the leaf
# `multical.measurement.errors` (as `multical.robots` does) does not import the session module,
# which imports `multical.robots` back: `import multical.robots` on its own was a cycle.
_SESSION_NAMES = ("FORMAT", "SENSOR_HALF_RANGE_MM", "Session", "load_session", "session_from_dict")


def __getattr__(name: str) -> Any:
    if name not in _SESSION_NAMES:
        raise AttributeError(f"module 'multical.measurement' has no attribute {name!r}")
    value = getattr(importlib.import_module("multical.measurement.session"), name)
    globals()[name] = value
    return value


__all__ = [
    "FORMAT",
    "SENSOR_HALF_RANGE_MM",
    "InputError",
    "Session",
    "SessionError",
    "load_session",
    "session_from_dict",
]
