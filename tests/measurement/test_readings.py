"""The checks of one reading (multical.measurement.readings) that session files and the
service's gateway share: each names the field it was given and the fix."""

from __future__ import annotations

import pytest

from multical.measurement.readings import (
    SENSOR_HALF_RANGE_MM,
    ReadingError,
    check_displacement,
    check_joints,
    check_reading,
)


def test_a_good_reading_passes() -> None:
    edge = SENSOR_HALF_RANGE_MM
    check_reading([0, 10, 80, 0, 30, 0], [edge, -edge, 0.0], 6, "measurements[0]")


def test_the_joint_count_names_the_field_and_the_robot() -> None:
    with pytest.raises(ReadingError) as info:
        check_reading([0, 10, 80, 0, 30], [0.0, 0.0, 0.0], 6, "body[2]")
    assert info.value.field == "body[2].joints_deg"
    assert info.value.reason == "has 5 values; the robot has 6 joints"
    with pytest.raises(ReadingError, match="has 7 values; the robot has 6 joints"):
        check_joints([0.0] * 7, 6, "targets[0].joints_deg")


@pytest.mark.parametrize("axis, value", [("x", 15.001), ("y", -20.0), ("z", 1e9)])
def test_a_displacement_outside_the_sensors_names_the_axis(axis: str, value: float) -> None:
    d = [0.0, 0.0, 0.0]
    d["xyz".index(axis)] = value
    with pytest.raises(ReadingError) as info:
        check_reading([0.0] * 6, d, 6, "measurements[12]")
    assert info.value.field == "measurements[12].displacement_mm"
    assert info.value.reason.startswith(f"{axis} = {value} mm is outside the sensors' +-15 mm")
    assert "re-zero the device" in info.value.reason
    with pytest.raises(ReadingError):
        check_displacement(d, "d")
