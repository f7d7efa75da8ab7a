"""The MultiCal measurement model and the session interchange format."""

from multical.measurement.errors import InputError, SessionError
from multical.measurement.session import (
    FORMAT,
    SENSOR_HALF_RANGE_MM,
    Session,
    load_session,
    session_from_dict,
)

__all__ = [
    "FORMAT",
    "SENSOR_HALF_RANGE_MM",
    "InputError",
    "Session",
    "SessionError",
    "load_session",
    "session_from_dict",
]
