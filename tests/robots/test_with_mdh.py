"""``Robot.with_mdh``: the same robot with another table, without re-validating a same-shape
one (the calibrated robot of every ``calibrate``), and checked when the shape changes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from multical.robots import Robot, preset


@pytest.mark.parametrize("model", ["staubli_tx90", "kr16"])
def test_with_mdh_equals_replace(model):
    robot = preset(model)
    before = robot.mdh.copy()
    table = robot.mdh + 1e-3
    new = robot.with_mdh(table.tolist())  # a list too: converted to float64
    expected = dataclasses.replace(robot, mdh=table)
    assert isinstance(new, Robot) and new.mdh.dtype == np.float64
    for f in dataclasses.fields(Robot):
        a, b = getattr(new, f.name), getattr(expected, f.name)
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            np.testing.assert_array_equal(a, b)
        else:
            assert a == b, f.name
    np.testing.assert_array_equal(robot.mdh, before)  # the original is unchanged
    with pytest.raises(dataclasses.FrozenInstanceError):
        new.mdh = table  # type: ignore[misc]


def test_with_mdh_of_another_shape_is_validated():
    robot = preset("staubli_tx90")
    with pytest.raises(ValueError, match="joint_limits_rad has shape"):
        robot.with_mdh(np.zeros((5, 5)))
    with pytest.raises(ValueError, match="mdh has shape"):
        robot.with_mdh(np.zeros((6, 4)))
