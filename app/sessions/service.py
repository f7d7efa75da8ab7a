"""Sessions: upload a multical.session/1 document, export one. Never commits."""

from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from app.errors import ProblemError
from app.models import Cell, MeasurementSession, User
from app.robots import service as robots
from app.schemas import require_finite
from app.sessions import repository
from app.sessions.schemas import SessionUpload
from multical.measurement.errors import InputError
from multical.measurement.session import session_from_dict

FORMAT = "multical.session/1"
SESSION_V2_FORMAT = "multical.session/2"
TRACKER_SOURCE = "tracker"
"""``source`` of an uploaded tracker session: its document (robot and ``tracker`` section)
is kept in ``setup``; it has no device readings (app/recalibration/tracker.py)."""
CONSTRAINTS_SOURCE = "constraints"
"""``source`` of an uploaded point-constraint session: its document (robot and
``constraints`` block) is kept in ``setup``; no device readings
(app/recalibration/constraints.py)."""
UPLOADED_SOURCES = (TRACKER_SOURCE, CONSTRAINTS_SOURCE)
"""The uploaded sessions identified by the service's gate: ``source`` is also the name of
the document's section kept in ``setup``."""


def setup_of_cell(db: Session, cell: Cell) -> tuple[dict[str, Any], int, int | None, int | None]:
    """The cell's robot, current rod and fixture in multical.session/1 shape (for snapshots)."""
    robot = robots.robot_of_cell(db, cell.id)
    if robot is None:
        raise ProblemError(409, f"cell {cell.id} has no robot yet", field="body.cell_id")
    rod, fixture = robots.current_rod(db, cell.id), robots.current_fixture(db, cell.id)
    setup: dict[str, Any] = {
        "robot": {
            "model": robot.model,
            "mdh": robot.nominal_mdh,
            "joint_limits_deg": robot.joint_limits_deg,
        }
    }
    active = robots.active_version(db, robot.id)
    if active is not None:
        setup["parameter_version_id"] = active.id
    if rod is not None:
        setup["rod"] = {"l1_mm": rod.l1_mm, "l2_mm": rod.l2_mm, "gamma_deg": rod.gamma_deg}
    if fixture is not None:
        setup["fixture"] = {
            "positions_mm": fixture.positions_mm,
            "home_position": fixture.home_position,
        }
    return setup, robot.id, rod.id if rod else None, fixture.id if fixture else None


def new_gateway_session(
    db: Session, cell: Cell, kind: str, created_by_id: int | None = None
) -> MeasurementSession:
    """The session a gateway job's readings go into, with the cell's setup as it is now."""
    setup, robot_id, rod_id, fixture_id = setup_of_cell(db, cell)
    ms = MeasurementSession(
        cell_id=cell.id,
        robot_id=robot_id,
        rod_id=rod_id,
        fixture_id=fixture_id,
        kind=kind,
        source="gateway",
        setup=setup,
        created_by_id=created_by_id,
    )
    db.add(ms)
    db.flush()
    return ms


# what a device session's upload does not store, and where each goes instead
OTHER_KINDS = {
    "tracker": "tracker points go to POST /api/v1/robots/{robot_id}/tracker-sessions",
    "constraints": ("point constraints go to POST /api/v1/robots/{robot_id}/constraint-sessions"),
}


def refuse_other_kinds(doc: Any) -> None:
    """A device session's document holds device readings only: a tracker or point-constraint
    section beside them would be dropped without a word, so it is refused naming it."""
    if not isinstance(doc, dict):
        return  # the session's own validation names what is wrong
    for key, where in OTHER_KINDS.items():
        if key in doc:
            mixed = (
                " (a mixed session is identified by `multical calibrate`)"
                if ("measurements" in doc)
                else ""
            )
            raise ProblemError(
                422,
                f"is not stored with device readings{mixed}: {where}",
                field=f"body.session.{key}",
            )


def upload(db: Session, body: SessionUpload, actor: User) -> MeasurementSession:
    cell = robots.get_cell(db, body.cell_id, "body.cell_id")
    require_finite(body.session, "body.session")
    refuse_other_kinds(body.session)
    try:
        session_from_dict(body.session, min_readings=1)
    except InputError as exc:
        field = f"body.session.{exc.field}" if exc.field else "body.session"
        raise ProblemError(422, exc.reason, field=field) from None
    _, robot_id, rod_id, fixture_id = setup_of_cell(db, cell)
    doc = body.session
    setup = {k: doc[k] for k in ("robot", "rod", "fixture") if k in doc}
    ms = MeasurementSession(
        cell_id=cell.id,
        robot_id=robot_id,
        rod_id=rod_id,
        fixture_id=fixture_id,
        kind=body.kind,
        source="upload",
        setup=setup,
        note=body.note,
        created_by_id=actor.id,
    )
    db.add(ms)
    db.flush()
    rows = [
        {
            "session_id": ms.id,
            "position": int(m["position"]),
            "joints_deg": [float(v) for v in m["joints_deg"]],
            "displacement_mm": [float(v) for v in m["displacement_mm"]],
        }
        for m in doc["measurements"]
    ]
    repository.add_readings(db, rows)
    return ms


def n_points(ms: MeasurementSession) -> int | None:
    """The tracker points of an uploaded tracker session (None: another session)."""
    if ms.source != TRACKER_SOURCE:
        return None
    return len((ms.setup.get("tracker") or {}).get("points") or [])


def n_constraints(ms: MeasurementSession) -> int | None:
    """The readings of an uploaded point-constraint session, over all its placements (None:
    another session)."""
    if ms.source != CONSTRAINTS_SOURCE:
        return None
    groups = (ms.setup.get("constraints") or {}).get("placements") or []
    return sum(len(g.get("readings") or []) for g in groups)


def uploaded_document(ms: MeasurementSession) -> dict[str, Any]:
    """An uploaded tracker or point-constraint session as multical.session/2 (``multical
    calibrate`` reads it)."""
    assert ms.source in UPLOADED_SOURCES
    return {"format": SESSION_V2_FORMAT, "robot": dict(ms.setup["robot"]),
            ms.source: ms.setup[ms.source]}  # fmt: skip


def export(db: Session, ms: MeasurementSession) -> dict[str, Any]:
    """The session as multical.session/1 (readings in the order received), or an uploaded
    tracker or point-constraint session as multical.session/2."""
    if ms.source in UPLOADED_SOURCES:
        return uploaded_document(ms)
    readings = repository.readings(db, ms.id)
    doc: dict[str, Any] = {"format": FORMAT}
    for key in ("robot", "rod", "fixture"):
        if key in ms.setup:
            doc[key] = dict(ms.setup[key])
    if "fixture" in doc:
        doc["fixture"].pop("home_position", None)
    doc["measurements"] = [
        {"position": r.position, "joints_deg": r.joints_deg, "displacement_mm": r.displacement_mm}
        for r in readings
    ]
    return doc
