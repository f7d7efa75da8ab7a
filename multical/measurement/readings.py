"""What one reading may hold: the checks shared by the session file
(:mod:`multical.measurement.session`) and the service's gateway (readings posted by a cell,
job targets), so the three say the same thing in the same words.

joints_deg : (N,) the joint angles as reached, deg; displacement_mm : (3,) the three sensors'
readings about the datum point, along W, mm. Each check raises :class:`ReadingError` naming
the field it was given (``measurements[12].joints_deg``, ``body[3].displacement_mm``).
"""

from __future__ import annotations

from collections.abc import Sequence

from multical.measurement.errors import InputError

# the sensors' range is 30 mm and the datum is at mid-range (the device, digest.md)
SENSOR_HALF_RANGE_MM = 15.0


class ReadingError(InputError):
    """A reading whose values cannot be right; ``field`` says which, the message the fix."""


def check_joints(joints_deg: Sequence[float], n_joints: int, field: str) -> None:
    """One angle per joint of the robot (``field`` names the joints_deg list)."""
    if len(joints_deg) != n_joints:
        raise ReadingError(field, f"has {len(joints_deg)} values; the robot has {n_joints} joints")


def check_displacement(displacement_mm: Sequence[float], field: str) -> None:
    """Each axis within the sensors' range about the datum (``field`` names the list)."""
    for axis, v in zip("xyz", displacement_mm, strict=True):
        if abs(v) > SENSOR_HALF_RANGE_MM:
            raise ReadingError(
                field,
                f"{axis} = {v} mm is outside the sensors' +-{SENSOR_HALF_RANGE_MM:g} mm about "
                "the datum; re-zero the device or drop the reading",
            )


def check_reading(
    joints_deg: Sequence[float], displacement_mm: Sequence[float], n_joints: int, field: str
) -> None:
    """Both checks of the reading at ``field`` (its fields: ``{field}.joints_deg`` and
    ``{field}.displacement_mm``)."""
    check_joints(joints_deg, n_joints, f"{field}.joints_deg")
    check_displacement(displacement_mm, f"{field}.displacement_mm")
