"""MultiCal: onsite kinematic calibration of robot manipulators with an in-contact device.

Public API::

    import multical
    session = multical.load_session("session.json")     # multical.session/1
    result = multical.calibrate(session)                # CalibrationResult
    xyz_mm = result.predict(joints_deg)                 # (n, 3) TCP in the base frame
    result.save("result.json")                          # multical.result/1
    result = multical.load_result("result.json")
"""

from multical.identify import CalibrationResult, NoiseModel, calibrate, load_result
from multical.measurement import InputError, Session, SessionError, load_session
from multical.robots import Robot, Rod, preset, staubli_tx90

__version__ = "0.1.0"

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
