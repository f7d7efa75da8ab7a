"""An uploaded point-constraint session's readings as the 3D view draws them, in the robot
base frame (MDH frame 0, as the drawn model's TCPs), mm: the tracker view's
:class:`app.viewer.tracker_points.TrackerPoints` with ``kind == "constraints"``.

Per reading: the model's **predicted ball centre** at its joints, and its **socket** as the
model fitted it (the placement's socket line at the socket's position along it). The
**residual** is ``socket - ball`` (base frame, mm); its length is the number the
recalibration's validation scores. The readings split as the gate splits them
(:func:`app.recalibration.constraints.split`): every 4th of each placement's socket is held
out, and the held-out mean and max are the recalibration's ``after_mean_mm`` /
``after_max_mm`` (the session page's "Held out, candidate" row).

The model is the candidate or active version made from the session (its
``constraints_result``: the ball's offset and the placements' lines, with the version's
flange table). Without one, the nominal model with only the ball and the placements fitted
to the kept readings (``calibrate_constraints`` with no parameters), said in ``model``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from app.models import MeasurementSession, Robot
from app.recalibration.constraints import split
from app.robots import repository as robots
from app.robots.kinematics import library_robot
from app.sessions.service import uploaded_document
from app.viewer import tracker_points
from multical.identify.constraints import ball_in_base_mm, calibrate_constraints
from multical.measurement.constraints import ConstraintSession, parse_constraints
from multical.measurement.errors import InputError


def _sockets_mm(doc: dict[str, Any], session: ConstraintSession) -> np.ndarray:
    """(n, 3) each reading's socket from a constraints result's placements, mm."""
    lines = {p["name"]: p for p in doc["placements"]}
    out = np.empty((session.n_readings, 3))
    for j, name in enumerate(session.placements):
        rows = session.placement_index == j
        line = lines[name]
        x = session.sockets_x_mm[session.socket_index[rows]]
        origin = np.asarray(line["origin_base_mm"], float)
        out[rows] = origin + x[:, None] * np.asarray(line["direction_base"], float)
    return out


def load(db: Session, robot: Robot, ms: MeasurementSession) -> tracker_points.TrackerPoints:
    """The session's readings (module doc); InputError when its document or the version's
    constraints result cannot be read, or the nominal fit fails."""
    session = parse_constraints(uploaded_document(ms), library_robot(robot))
    kept, out = split(session)
    mask = np.zeros(session.n_readings, dtype=bool)
    mask[out] = True
    version = robots.version_of_session(db, ms.id)
    doc = (version.result or {}).get("constraints_result") if version is not None else None
    version_id: int | None
    number: int | None
    if version is not None and doc is not None:
        try:
            mdh = library_robot(robot, version.mdh).mdh
            ball = ball_in_base_mm(mdh, np.asarray(doc["tool_frameN_mm"], float),
                                   session.joints_rad)  # fmt: skip
            sockets = _sockets_mm(doc, session)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError("constraints_result", f"cannot be read ({exc})") from None
        model = f"{version.status} v{version.version} (made from this session)"
        version_id, number = version.id, version.version
    else:
        try:
            fit = calibrate_constraints(session.subset(kept), parameters=[])
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise InputError("constraints", f"the nominal model cannot be fitted ({exc})") from None
        ball = fit.predict_base_mm(session.joints_rad)
        sockets = np.empty_like(ball)
        for j, name in enumerate(session.placements):
            rows = session.placement_index == j
            sockets[rows] = fit.socket_base_mm(name, session.socket_index[rows])
        model = "nominal model (no version from this session yet)"
        version_id = number = None
    return tracker_points.TrackerPoints(
        session_id=ms.id,
        version_id=version_id,
        version=number,
        model=model,
        measured_base_mm=sockets,
        predicted_base_mm=ball,
        held_out=mask,
        T_base_I=np.eye(4),
        kind="constraints",
    )
