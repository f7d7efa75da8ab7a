"""``multical.session/2``: tracker points beside the device readings; version 1 still read.

Each malformed document names the field and the fix, as version 1's validation does.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from multical.identify.calibrate import calibrate
from multical.measurement.errors import SessionError
from multical.measurement.session import (
    FORMAT,
    FORMAT_V2,
    Session,
    load_measurements,
    load_session,
    session_from_dict,
)
from multical.measurement.tracker import TrackerSession

EXAMPLE = Path(__file__).resolve().parents[1] / "data" / "examples" / "tx90-session.json"


def _tracker_doc(n: int = 12) -> dict[str, Any]:
    rng = np.random.default_rng(0)
    return {
        "format": FORMAT_V2,
        "robot": {"file": "ur10e"},
        "tracker": {
            "instrument": "a laser tracker",
            "target_offset_mm": [0, 0, 100],
            "points": [
                {
                    "joints_deg": rng.uniform(-170, 170, 6).round(6).tolist(),
                    "position_mm": rng.uniform(-1000, 1000, 3).round(6).tolist(),
                    "sigma_mm": [0.01, 0.02, 0.015],
                }
                for _ in range(n)
            ],
        },
    }


def test_version_1_is_still_read_and_calibrates_as_before():
    doc = json.loads(EXAMPLE.read_text())
    assert doc["format"] == FORMAT
    old = load_session(EXAMPLE)
    either = load_measurements(EXAMPLE)
    assert isinstance(either, Session)
    assert np.array_equal(either.p_W_mm, old.p_W_mm)
    # a version-2 document with device readings reads and calibrates exactly as version 1
    doc["format"] = FORMAT_V2
    v2 = session_from_dict(doc)
    a, b = calibrate(old), calibrate(v2)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.T_base_W, b.T_base_W)
    assert old.to_dict()["format"] == FORMAT  # device sessions are still written as version 1


def test_a_tracker_session_round_trips():
    s = load_measurements(_tracker_doc())
    assert isinstance(s, TrackerSession)
    assert s.n_readings == 12 and s.sigma_I_mm is not None
    assert s.instrument == "a laser tracker"
    again = load_measurements(json.loads(json.dumps(s.to_dict())))
    assert isinstance(again, TrackerSession)
    assert np.abs(again.joints_rad - s.joints_rad).max() < 1e-9
    assert np.array_equal(again.points_I_mm, s.points_I_mm)
    assert again.sigma_I_mm is not None and s.sigma_I_mm is not None
    assert np.array_equal(again.sigma_I_mm, s.sigma_I_mm)
    assert np.allclose(again.target_frameN_mm, s.target_frameN_mm)


def test_a_scalar_sigma_applies_to_every_coordinate_and_sigma_is_optional(tmp_path):
    doc = _tracker_doc()
    for p in doc["tracker"]["points"]:
        p["sigma_mm"] = 0.02
    s = load_measurements(doc)
    assert isinstance(s, TrackerSession) and s.sigma_I_mm is not None
    assert np.all(s.sigma_I_mm == 0.02)
    for p in doc["tracker"]["points"]:
        del p["sigma_mm"]
    path = tmp_path / "t.json"
    path.write_text(json.dumps(doc))
    s = load_measurements(path)
    assert isinstance(s, TrackerSession) and s.sigma_I_mm is None


def _set(doc: dict[str, Any], path: tuple[Any, ...], value: Any) -> None:
    d: Any = doc
    for key in path[:-1]:
        d = d[key]
    if value is _DROP:
        del d[path[-1]]
    else:
        d[path[-1]] = value


_DROP = object()
P = ("tracker", "points")


@pytest.mark.parametrize(
    ("path", "value", "field", "reason"),
    [
        (("format",), "multical.session/3", "format", "expected 'multical.session/1'"),
        ((*P, 3, "position_mm"), _DROP, "tracker.points[3].position_mm", "is missing"),
        ((*P, 3, "position_mm"), [1, 2], "tracker.points[3].position_mm", "has 2 values"),
        ((*P, 3, "position_mm", 1), float("nan"), "tracker.points[3].position_mm[1]", "finite"),
        ((*P, 3, "position_mm", 0), 5e6, "tracker.points[3].position_mm", "in mm (not um)"),
        ((*P, 2, "joints_deg"), [0, 0, 0], "tracker.points[2].joints_deg", "the robot has 6"),
        ((*P, 4, "sigma_mm"), 0, "tracker.points[4].sigma_mm", "must be > 0 mm"),
        ((*P, 4, "sigma_mm"), _DROP, "tracker.points[4].sigma_mm", "every point or none"),
        (("tracker", "target_offset_mm"), [0, 0], "tracker.target_offset_mm", "has 2 values"),
        (("tracker", "points"), _DROP, "tracker.points", "is missing"),
        (("tracker", "points"), "x", "tracker.points", "expected a list"),
        (("tracker", "instrument"), "", "tracker.instrument", "non-empty"),
        (("measurements",), [], "rod", "is missing"),  # a mixed session: the device part
    ],
)
def test_bad_tracker_documents_name_the_field_and_the_fix(path, value, field, reason):
    doc = _tracker_doc()
    _set(doc, path, value)
    with pytest.raises(SessionError) as err:
        load_measurements(copy.deepcopy(doc))
    assert err.value.field == field
    assert reason in err.value.reason


def test_a_duplicate_and_too_few_points_are_refused():
    doc = _tracker_doc()
    doc["tracker"]["points"][5]["joints_deg"] = doc["tracker"]["points"][1]["joints_deg"]
    with pytest.raises(SessionError, match=r"tracker.points\[5\]: repeats tracker.points\[1\]"):
        load_measurements(doc)
    with pytest.raises(SessionError, match=r"tracker\.points: has 5 points; .* at least 11"):
        load_measurements(_tracker_doc(5))


def test_the_device_reading_loader_points_a_tracker_session_elsewhere():
    with pytest.raises(SessionError, match="measurements: is missing: this session holds tracker"):
        session_from_dict(_tracker_doc())


def test_the_offset_survives_a_round_trip_with_a_tilted_flange():
    """A robot whose flange is not MDH frame N: the session's offset is in the flange frame,
    written back in frame N with the robot's inline rows."""
    from dataclasses import replace

    from multical.kinematics.transforms import make_T, rot_x

    s = load_measurements(_tracker_doc())
    assert isinstance(s, TrackerSession)
    tilted = replace(s.robot, T_frameN_flange=make_T(rot_x(np.pi / 2), [0.0, 0.0, 10.0]))
    doc = _tracker_doc()
    s2 = measurements_from_dict_with(doc, tilted)
    assert s2.target_frameN_mm == pytest.approx([0.0, -100.0, 10.0])
    again = load_measurements(json.loads(json.dumps(s2.to_dict())))
    assert isinstance(again, TrackerSession)
    assert again.target_frameN_mm == pytest.approx(s2.target_frameN_mm)


def measurements_from_dict_with(doc: dict[str, Any], robot: Any) -> TrackerSession:
    from multical.measurement.tracker import parse_tracker

    return parse_tracker(doc, robot)


def _pose_doc(n: int = 12) -> dict[str, Any]:
    """Points whose even readings are poses (the probe's orientation, with its sigma)."""
    doc = _tracker_doc(n)
    rng = np.random.default_rng(1)
    doc["tracker"]["target_orientation_xyz_deg"] = [0.0, 0.0, 90.0]
    for i, p in enumerate(doc["tracker"]["points"]):
        p["temperature_C"] = 21.5 + 0.01 * i
        if i % 2 == 0:
            p["orientation_xyz_deg"] = rng.uniform(-170, 170, 3).round(6).tolist()
            p["sigma_deg"] = [0.002, 0.003, 0.004]
    return doc


def test_a_session_of_points_and_poses_round_trips():
    from multical.measurement.tracker import R_from_xyz_deg

    doc = _pose_doc()
    s = load_measurements(doc)
    assert isinstance(s, TrackerSession) and s.R_I_probe is not None
    assert s.pose_mask.tolist() == [i % 2 == 0 for i in range(12)]
    # intrinsic x-y-z angles: R = Rx(rx) Ry(ry) Rz(rz)
    from multical.kinematics.transforms import rot_x, rot_y, rot_z

    a = np.deg2rad(doc["tracker"]["points"][0]["orientation_xyz_deg"])
    assert np.abs(s.R_I_probe[0] - rot_x(a[0]) @ rot_y(a[1]) @ rot_z(a[2])).max() < 1e-12
    # one isotropic sigma per pose: the RMS of the three angles'
    assert s.sigma_rot_rad is not None
    assert s.sigma_rot_rad[0] == pytest.approx(np.deg2rad(np.sqrt((4 + 9 + 16) / 3) * 1e-3))
    assert np.isnan(s.sigma_rot_rad[1])
    assert s.tool_R_frameN_probe == pytest.approx(R_from_xyz_deg([0.0, 0.0, 90.0]))
    assert s.temperature_C is not None and s.temperature_C[3] == pytest.approx(21.53)
    again = load_measurements(json.loads(json.dumps(s.to_dict())))
    assert isinstance(again, TrackerSession) and again.R_I_probe is not None
    assert np.array_equal(again.pose_mask, s.pose_mask)
    assert np.abs(again.R_I_probe[s.pose_mask] - s.R_I_probe[s.pose_mask]).max() < 1e-9
    assert again.sigma_rot_rad is not None
    assert np.allclose(again.sigma_rot_rad[s.pose_mask], s.sigma_rot_rad[s.pose_mask])
    assert np.allclose(again.tool_R_frameN_probe, s.tool_R_frameN_probe)
    assert again.temperature_C is not None
    assert np.allclose(again.temperature_C, s.temperature_C)
    # a subset keeps every per-reading array
    sub = s.subset([0, 1])
    assert sub.R_I_probe is not None and sub.pose_mask.tolist() == [True, False]


@pytest.mark.parametrize(
    ("path", "value", "field", "reason"),
    [
        ((*P, 1, "sigma_deg"), 0.01, "tracker.points[1].sigma_deg", "without orientation_xyz_deg"),
        ((*P, 2, "sigma_deg"), _DROP, "tracker.points[2].sigma_deg", "every pose or none"),
        ((*P, 2, "sigma_deg"), -1, "tracker.points[2].sigma_deg", "must be > 0 deg"),
        ((*P, 2, "orientation_xyz_deg"), [1, 2], "tracker.points[2].orientation_xyz_deg",
         "has 2 values"),
        ((*P, 2, "orientation_xyz_deg"), [0, 0, 6000], "tracker.points[2].orientation_xyz_deg",
         "in degrees"),
        ((*P, 3, "temperature_C"), _DROP, "tracker.points[3].temperature_C", "every point"),
        (("tracker", "target_orientation_xyz_deg"), [0], "tracker.target_orientation_xyz_deg",
         "has 1 value"),
    ],
)  # fmt: skip
def test_bad_poses_name_the_field_and_the_fix(path, value, field, reason):
    doc = _pose_doc()
    _set(doc, path, value)
    with pytest.raises(SessionError) as err:
        load_measurements(copy.deepcopy(doc))
    assert err.value.field == field
    assert reason in err.value.reason
