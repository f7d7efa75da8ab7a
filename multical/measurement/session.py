"""The ``multical.session/1`` and ``/2`` interchange formats (docs/formats.md) and the
measurement model of device readings.

Version 2 adds tracker points (:mod:`multical.measurement.tracker`); a version-2 document with
device readings reads exactly as version 1. :func:`load_session` gives device-reading sessions,
:func:`load_measurements` either kind.

A reading is taken with the device at mounting position j: the ball centre in the device frame
W is ``p_W = P_j + displacement`` (digest Eq. 2), where ``P_j`` is the CMM-measured datum of
position j and the displacement is what the three orthogonal sensors read about their datum.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from multical.measurement.errors import SessionError
from multical.measurement.fields import number as _number
from multical.measurement.fields import vector as _vector
from multical.measurement.readings import SENSOR_HALF_RANGE_MM as SENSOR_HALF_RANGE_MM
from multical.measurement.readings import ReadingError, check_displacement, check_joints
from multical.measurement.tracker import TrackerSession, parse_tracker
from multical.robots.errors import RobotError
from multical.robots.files import load_robot
from multical.robots.model import Robot
from multical.robots.presets import PRESETS, preset
from multical.robots.rod import Rod

Array = NDArray[np.float64]

FORMAT = "multical.session/1"
FORMAT_V2 = "multical.session/2"
FORMATS = (FORMAT, FORMAT_V2)
"""The session formats read; device-reading sessions are written as version 1."""
MDH_FIELDS = ("theta_deg", "d_mm", "a_mm", "alpha_deg", "beta_deg")


@dataclass(frozen=True)
class Session:
    """A validated measurement session.

    robot : nominal robot (flange model); rod : the measuring rod;
    fixture_positions_W_mm : (p, 3) datum of each mounting position in W, mm;
    position_index : (n,) 0-based mounting position of each reading;
    joints_rad : (n, N) joint angles as reached, rad;
    displacement_mm : (n, 3) sensor readings about the datum, along W's axes, mm.
    """

    robot: Robot
    rod: Rod
    fixture_positions_W_mm: Array
    position_index: NDArray[np.int64]
    joints_rad: Array
    displacement_mm: Array

    @property
    def n_readings(self) -> int:
        return int(self.joints_rad.shape[0])

    @cached_property
    def p_W_mm(self) -> Array:
        """(n, 3) measured ball centres in the device frame W, mm (Eq. 2). Read-only."""
        p = self.fixture_positions_W_mm[self.position_index] + self.displacement_mm
        p.flags.writeable = False
        return p

    @cached_property
    def tcp_mdh(self) -> Array:
        """(N, 5) nominal TCP model: the flange table with the rod folded into the last link.

        Read-only (computed once; a Session is immutable)."""
        m = self.rod.tcp_mdh(self.robot.mdh)
        m.flags.writeable = False
        return m

    def to_dict(self) -> dict[str, Any]:
        """The session as a ``multical.session/1`` document (mm, degrees)."""
        return {
            "format": FORMAT,
            "robot": {
                "model": self.robot.model,
                "mdh": self.robot.mdh_rows(),
                "joint_limits_deg": np.rad2deg(self.robot.joint_limits_rad).tolist(),
            },
            "rod": {
                "l1_mm": self.rod.l1_mm,
                "l2_mm": self.rod.l2_mm,
                "gamma_deg": self.rod.gamma_deg,
            },
            "fixture": {"positions_mm": self.fixture_positions_W_mm.tolist()},
            "measurements": [
                {
                    "position": int(j) + 1,
                    "joints_deg": [round(float(v), 9) for v in np.rad2deg(q)],
                    "displacement_mm": [round(float(v), 9) for v in d],
                }
                for j, q, d in zip(
                    self.position_index, self.joints_rad, self.displacement_mm, strict=True
                )
            ],
        }

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    def subset(self, index: NDArray[np.int64] | list[int]) -> Session:
        """The readings at ``index`` only (same robot, rod and fixture)."""
        idx = np.asarray(index)
        return Session(
            self.robot,
            self.rod,
            self.fixture_positions_W_mm,
            self.position_index[idx],
            self.joints_rad[idx],
            self.displacement_mm[idx],
        )


# --- validation helpers: each names the field it refuses -----------------------------------


def _object(value: Any, field: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise SessionError(field, f"expected an object, got {type(value).__name__}")
    return value


def _require(obj: dict[str, Any], key: str, field: str) -> Any:
    if key not in obj:
        raise SessionError(f"{field}.{key}" if field else key, "is missing")
    return obj[key]


def _parse_robot(doc: dict[str, Any], base_dir: Path | None = None) -> Robot:
    robot = _object(_require(doc, "robot", ""), "robot")
    if "file" in robot and "mdh" not in robot:
        # a robot description file or preset name instead of inline rows (docs/formats.md)
        if not isinstance(robot["file"], str) or not robot["file"]:
            raise SessionError("robot.file", "expected a robot file path or a preset name")
        try:
            return load_robot(robot["file"], base_dir)
        except RobotError as exc:
            raise SessionError("robot.file", str(exc)) from None
    model = robot.get("model", "custom")
    if not isinstance(model, str) or not model:
        raise SessionError("robot.model", "expected a non-empty string")
    rows_in = robot.get("mdh")
    if rows_in is None:
        if model not in PRESETS:
            raise SessionError(
                "robot.mdh",
                f"is missing and {model!r} is not a known model "
                f"({', '.join(sorted(PRESETS))}); give the MDH table",
            )
        return preset(model)
    if not isinstance(rows_in, list) or not rows_in:
        raise SessionError("robot.mdh", "expected a non-empty list of MDH rows")
    rows = []
    for i, row in enumerate(rows_in):
        f = f"robot.mdh[{i}]"
        row = _object(row, f)
        parsed = {}
        for key in MDH_FIELDS:
            if key not in row:
                if key == "beta_deg":
                    parsed[key] = 0.0
                    continue
                raise SessionError(
                    f"{f}.{key}", f"is missing; each row needs {', '.join(MDH_FIELDS)}"
                )
            parsed[key] = _number(row[key], f"{f}.{key}")
        rows.append(parsed)
    limits = robot.get("joint_limits_deg")
    if limits is not None:
        if not isinstance(limits, list) or len(limits) != len(rows):
            raise SessionError(
                "robot.joint_limits_deg", f"expected {len(rows)} [lower, upper] pairs"
            )
        lim = [
            _vector(v, f"robot.joint_limits_deg[{i}]", 2, "lower, upper in degrees")
            for i, v in enumerate(limits)
        ]
        for i, (lo, hi) in enumerate(lim):
            if lo >= hi:
                raise SessionError(
                    f"robot.joint_limits_deg[{i}]", f"lower {lo} is not below upper {hi}"
                )
        return Robot.from_rows(model, rows, np.array(lim))
    if model in PRESETS and len(rows) == preset(model).n_joints:
        return Robot.from_rows(model, rows, np.rad2deg(preset(model).joint_limits_rad))
    return Robot.from_rows(model, rows)


def _parse_rod(doc: dict[str, Any]) -> Rod:
    rod = _object(_require(doc, "rod", ""), "rod")
    l1 = _number(_require(rod, "l1_mm", "rod"), "rod.l1_mm")
    l2 = _number(_require(rod, "l2_mm", "rod"), "rod.l2_mm")
    gamma = _number(_require(rod, "gamma_deg", "rod"), "rod.gamma_deg")
    if l1 < 0 or l2 < 0:
        raise SessionError("rod", f"segment lengths must be >= 0 mm, got l1_mm={l1}, l2_mm={l2}")
    return Rod(l1, l2, gamma)


def _parse_fixture(doc: dict[str, Any]) -> Array:
    fixture = _object(_require(doc, "fixture", ""), "fixture")
    positions = _require(fixture, "positions_mm", "fixture")
    if not isinstance(positions, list) or not positions:
        raise SessionError("fixture.positions_mm", "expected a non-empty list of [x, y, z] in mm")
    return np.array(
        [
            _vector(p, f"fixture.positions_mm[{i}]", 3, "x, y, z in mm")
            for i, p in enumerate(positions)
        ]
    )


def session_from_dict(
    doc: Any, *, min_readings: int | None = None, base_dir: Path | None = None
) -> Session:
    """Validate a ``multical.session/1`` document and build a :class:`Session`.

    Raises :class:`SessionError` naming the first offending field. ``min_readings`` defaults to
    the number the default identification needs (unknowns / 3, plus one for spare equations).
    ``base_dir``: where a relative ``robot.file`` is (the session file's folder).
    """
    doc = _object(doc, "session")
    fmt = _format(doc)
    if fmt == FORMAT_V2 and "measurements" not in doc and "tracker" in doc:
        raise SessionError(
            "measurements",
            "is missing: this session holds tracker points (tracker.points), not device "
            "readings; calibrate it with `multical calibrate` (it tells the kinds apart) or "
            "load it with multical.measurement.session.load_measurements",
        )
    if fmt == FORMAT_V2 and "measurements" not in doc and "constraints" in doc:
        raise SessionError(
            "measurements",
            "is missing: this session holds point constraints (constraints.placements); load "
            "it with multical.measurement.constraints.load_constraints",
        )
    robot = _parse_robot(doc, base_dir)
    rod = _parse_rod(doc)
    positions = _parse_fixture(doc)
    meas = _require(doc, "measurements", "")
    if not isinstance(meas, list):
        raise SessionError("measurements", "expected a list of readings")
    N = robot.n_joints
    idx, joints, disp = [], [], []
    seen: dict[tuple[int, tuple[float, ...]], int] = {}
    for i, m in enumerate(meas):
        f = f"measurements[{i}]"
        m = _object(m, f)
        pos = _require(m, "position", f)
        if isinstance(pos, float) and pos.is_integer():
            pos = int(pos)
        if isinstance(pos, bool) or not isinstance(pos, int):
            raise SessionError(
                f"{f}.position", f"expected an integer 1..{len(positions)}, got {pos!r}"
            )
        if not 1 <= pos <= len(positions):
            raise SessionError(
                f"{f}.position",
                f"is {pos}; the fixture has {len(positions)} mounting positions "
                f"(1..{len(positions)})",
            )
        q_in = _require(m, "joints_deg", f)
        try:  # the checks the gateway makes too (multical.measurement.readings)
            if isinstance(q_in, list):  # the count first: its message names the fix
                check_joints(q_in, N, f"{f}.joints_deg")
            q = _vector(q_in, f"{f}.joints_deg", N, "joint angles in degrees")
            d_in = _require(m, "displacement_mm", f)
            d = _vector(d_in, f"{f}.displacement_mm", 3, "dx, dy, dz in mm")
            check_displacement(d, f"{f}.displacement_mm")
        except ReadingError as exc:
            raise SessionError(exc.field, exc.reason) from None
        key = (pos, tuple(q))
        if key in seen:
            raise SessionError(
                f,
                f"repeats measurements[{seen[key]}] (same position and joints_deg); "
                "a reading must be taken once — remove the duplicate",
            )
        seen[key] = i
        idx.append(pos - 1)
        joints.append(q)
        disp.append(d)
    if min_readings is None:
        from multical.identify.parameters import default_error_mask

        unknowns = int(default_error_mask(rod.tcp_mdh(robot.mdh)).sum()) + 6
        min_readings = unknowns // 3 + 1
    if len(meas) < min_readings:
        raise SessionError(
            "measurements",
            f"has {len(meas)} readings; identifying the errors and the device pose needs at least "
            f"{min_readings} (3 equations each, more than the unknowns) — "
            "measure more configurations",
        )
    return Session(
        robot,
        rod,
        positions,
        np.array(idx, dtype=np.int64),
        np.deg2rad(np.array(joints, dtype=float).reshape(-1, N)),
        np.array(disp, dtype=float).reshape(-1, 3),
    )


def _format(doc: dict[str, Any]) -> str:
    fmt = doc.get("format")
    if fmt not in FORMATS:
        raise SessionError(
            "format", f"is {fmt!r}; expected {FORMAT!r} (device readings) or {FORMAT_V2!r}"
        )
    return str(fmt)


@dataclass(frozen=True)
class MixedSession:
    """Device readings and tracker points of one robot (a ``multical.session/2`` document with
    both ``measurements`` and ``tracker``), identified together
    (:mod:`multical.identify.mixed`). Both parts hold the same nominal robot."""

    device: Session
    tracker: TrackerSession

    @property
    def robot(self) -> Robot:
        return self.device.robot

    @property
    def n_readings(self) -> int:
        return self.device.n_readings + self.tracker.n_readings

    def to_dict(self) -> dict[str, Any]:
        """The session as a ``multical.session/2`` document with both parts."""
        doc = self.device.to_dict()
        doc["format"] = FORMAT_V2
        doc["tracker"] = self.tracker.to_dict()["tracker"]
        return doc

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))


Measurements = Session | TrackerSession | MixedSession


def measurements_from_dict(doc: Any, *, base_dir: Path | None = None) -> Measurements:
    """Validate a session document of any kind: device readings (version 1, or version 2
    with ``measurements``), tracker points (version 2 with ``tracker``) or both (version 2
    with both: a :class:`MixedSession`; each part may be small, the mix must hold more
    equations than unknowns only when identified)."""
    doc = _object(doc, "session")
    fmt = _format(doc)
    if fmt == FORMAT or "tracker" not in doc:
        return session_from_dict(doc, base_dir=base_dir)
    if "measurements" in doc:
        device = session_from_dict(doc, min_readings=1, base_dir=base_dir)
        return MixedSession(device, parse_tracker(doc, device.robot, min_points=1))
    return parse_tracker(doc, _parse_robot(doc, base_dir))


def load_measurements(source: str | Path | dict[str, Any]) -> Measurements:
    """Load and validate a session of either kind (:func:`measurements_from_dict`)."""
    if isinstance(source, dict):
        return measurements_from_dict(source)
    path = Path(source)
    return measurements_from_dict(_read_json(path), base_dir=path.parent)


def load_session(source: str | Path | dict[str, Any]) -> Session:
    """Load and validate a session from a file path or an already parsed document."""
    if isinstance(source, dict):
        return session_from_dict(source)
    path = Path(source)
    return session_from_dict(_read_json(path), base_dir=path.parent)


def _read_json(path: Path) -> Any:
    try:
        text = path.read_text()
    except OSError as exc:
        raise SessionError("", f"cannot read session file {str(path)!r}: {exc.strerror}") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SessionError(
            "", f"{path} is not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None
    return doc
