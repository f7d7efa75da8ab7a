"""What the 3D view shows, read from the database (read-only) into float32 arrays.

Frames: ``base`` (robot base) and ``W`` (device frame). Everything in :class:`SceneData` is in
the base frame, mm, except ``fixture_W_mm``; ``T_base_W`` maps W to base (from the active
parameter version's result, else a rigid fit of the session's measured points onto the
nominal TCPs, so a never-calibrated robot still shows something sensible).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import Fixture, MeasurementSession, ParameterVersion, Reading, Robot

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
MAX_ERROR_POINTS = 5000
ERROR_SESSION_KINDS = ("check", "validation")


@dataclass(frozen=True)
class Choice:
    id: int
    label: str


@dataclass(frozen=True)
class SceneData:
    """robot_id, session_id : what is shown; fixture_W_mm : (5, 3) datums in W, mm;
    home_position : 1-based position holding the device; T_base_W : (4, 4), mm;
    tcp_mdh : (N, 5) the drawn model (calibrated if there is an active version), mm/rad;
    joints_rad : (n, N) the session's configurations; measured/nominal/calibrated : (n, 3)
    TCPs in base, mm; error_points : (m, 3) measured check/validation points in base, mm;
    error_vectors : (m, 3) calibrated prediction minus measured, mm; error_source : what the
    error map shows."""

    robot_id: int
    session_id: int | None
    calibrated: bool
    fixture_W_mm: F32
    home_position: int
    T_base_W: F64
    tcp_mdh: F64
    joints_rad: F64
    measured_mm: F32
    nominal_mm: F32
    calibrated_mm: F32
    error_points_mm: F32
    error_vectors_mm: F32
    error_source: str
    alarm_level_mm: float

    @property
    def error_mm(self) -> F32:
        return np.linalg.norm(self.error_vectors_mm, axis=1).astype(np.float32)


def robot_choices(db: Session) -> list[Choice]:
    return [Choice(r.id, f"{r.id}: {r.name}") for r in db.scalars(select(Robot).order_by(Robot.id))]


def session_choices(db: Session, robot_id: int) -> list[Choice]:
    rows = db.scalars(
        select(MeasurementSession)
        .where(MeasurementSession.robot_id == robot_id)
        .order_by(MeasurementSession.id.desc())
        .limit(200)
    )
    return [Choice(s.id, f"{s.id}: {s.kind} {s.created_at:%Y-%m-%d %H:%M}") for s in rows]


def default_session(db: Session, robot_id: int) -> int | None:
    """The latest calibration session, else the latest session of any kind."""
    for kinds in (("calibration",), ("calibration", "check", "validation")):
        found = db.scalar(
            select(MeasurementSession.id)
            .where(MeasurementSession.robot_id == robot_id, MeasurementSession.kind.in_(kinds))
            .order_by(MeasurementSession.id.desc())
            .limit(1)
        )
        if found is not None:
            return int(found)
    return None


def _readings(db: Session, session_ids: list[int], limit: int | None = None) -> list[Reading]:
    if not session_ids:
        return []
    stmt = select(Reading).where(Reading.session_id.in_(session_ids)).order_by(Reading.id.desc())
    if limit is not None:
        stmt = stmt.limit(limit)
    return list(db.scalars(stmt))


def _arrays(readings: list[Reading]) -> tuple[F64, F64, NDArray[np.int64]]:
    """(joints_rad (n, N), displacement_mm (n, 3), position index 0-based (n,))."""
    if not readings:
        return np.zeros((0, 6)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    q = np.deg2rad(np.array([r.joints_deg for r in readings], dtype=float))
    d = np.array([r.displacement_mm for r in readings], dtype=float)
    j = np.array([r.position - 1 for r in readings], dtype=np.int64)
    return q, d, j


def load(db: Session, robot_id: int, session_id: int | None) -> SceneData:
    """The scene for a robot and one of its sessions (None: no session; fixture and robot)."""
    from multical.identify import load_result
    from multical.kinematics.mdh import fk_tcp, mdh_from_rows
    from multical.kinematics.transforms import apply_T, kabsch
    from multical.robots.rod import Rod

    robot = db.get(Robot, robot_id)
    if robot is None:
        raise LookupError(f"robot {robot_id}")
    fixture = db.scalar(select(Fixture).where(Fixture.cell_id == robot.cell_id, Fixture.is_current))
    ms = db.get(MeasurementSession, session_id) if session_id is not None else None
    if ms is not None and ms.robot_id != robot_id:
        ms = None
    setup = ms.setup if ms is not None else {}
    positions = (setup.get("fixture") or {}).get("positions_mm") or (
        fixture.positions_mm if fixture else [[0.0, 0.0, 0.0]] * 5
    )
    fixture_W = np.asarray(positions, dtype=float)
    home = int(
        (setup.get("fixture") or {}).get("home_position")
        or (fixture.home_position if fixture else 1)
    )
    rod_doc = setup.get("rod") or {"l1_mm": 125.0, "l2_mm": 500.0, "gamma_deg": 90.0}
    rod = Rod(float(rod_doc["l1_mm"]), float(rod_doc["l2_mm"]), float(rod_doc["gamma_deg"]))
    nominal_rows = (setup.get("robot") or {}).get("mdh") or robot.nominal_mdh
    nominal_mdh = rod.tcp_mdh(mdh_from_rows(nominal_rows))

    active = db.scalar(
        select(ParameterVersion).where(
            ParameterVersion.robot_id == robot_id, ParameterVersion.status == "active"
        )
    )
    result = load_result(active.result) if active is not None else None

    readings = list(reversed(_readings(db, [ms.id]))) if ms is not None else []
    q, d, j = _arrays(readings)
    p_W = fixture_W[np.clip(j, 0, len(fixture_W) - 1)] + d
    nominal_tcp = fk_tcp(nominal_mdh, q) if len(q) else np.zeros((0, 3))
    if result is not None:
        T_base_W = np.asarray(result.T_base_W, dtype=float)
        calibrated_tcp = result.model_tcp_mm(q) if len(q) else np.zeros((0, 3))
        drawn_mdh = result.tcp_mdh
    else:
        T_base_W = kabsch(p_W, nominal_tcp) if len(q) >= 3 else np.eye(4)
        calibrated_tcp = nominal_tcp
        drawn_mdh = nominal_mdh
    measured = apply_T(T_base_W, p_W) if len(q) else np.zeros((0, 3))

    check_ids = [
        int(i)
        for i in db.scalars(
            select(MeasurementSession.id).where(
                MeasurementSession.robot_id == robot_id,
                MeasurementSession.kind.in_(ERROR_SESSION_KINDS),
            )
        )
    ]
    source = "check and validation readings"
    eq, ed, ej = _arrays(_readings(db, check_ids, MAX_ERROR_POINTS))
    if len(eq) == 0:
        eq, ed, ej, source = q, d, j, "this session's readings (no checks yet)"
    e_meas = apply_T(T_base_W, fixture_W[np.clip(ej, 0, len(fixture_W) - 1)] + ed)
    if len(eq) == 0:
        e_pred = np.zeros((0, 3))
    else:
        e_pred = result.model_tcp_mm(eq) if result is not None else fk_tcp(nominal_mdh, eq)
    return SceneData(
        robot_id=robot_id,
        session_id=ms.id if ms is not None else None,
        calibrated=result is not None,
        fixture_W_mm=fixture_W.astype(np.float32),
        home_position=home,
        T_base_W=T_base_W,
        tcp_mdh=np.asarray(drawn_mdh, dtype=float),
        joints_rad=q,
        measured_mm=np.asarray(measured, dtype=np.float32).reshape(-1, 3),
        nominal_mm=np.asarray(nominal_tcp, dtype=np.float32).reshape(-1, 3),
        calibrated_mm=np.asarray(calibrated_tcp, dtype=np.float32).reshape(-1, 3),
        error_points_mm=np.asarray(e_meas, dtype=np.float32).reshape(-1, 3),
        error_vectors_mm=np.asarray(e_pred - e_meas, dtype=np.float32).reshape(-1, 3),
        error_source=source,
        alarm_level_mm=float(robot.alarm_level_mm),
    )
