"""An uploaded tracker session's points as the 3D view draws them, in the robot base frame
(MDH frame 0, as the drawn model's TCPs), mm.

Per reading: the **measured** point, the instrument-frame point ``m_I`` mapped into the base
by the identified instrument frame ``T_base_I``, and the **model prediction**, the
identified model's target at the reading's joints (:func:`multical.identify.tracker.
tracker_predictor` on the ``tracker_result`` the version carries), mapped the same way. The
**residual** is ``measured - prediction`` (base frame, mm); its length is the instrument
frame's ``|m_I - prediction_I|``, the number the recalibration's validation scores. The
readings split as the service's gate splits them (:func:`app.recalibration.uploaded.
held_out`): the calibration points identified the model, every 4th is held out; the held-out
mean and max are the recalibration's ``after_mean_mm`` / ``after_max_mm`` (the session page's
"Held out, candidate" row), recomputed here from the stored version.

The model is the candidate or active version made from the session. Without one (still
solving, failed, rejected), the nominal model's prediction is drawn: the instrument frame and
the target fitted to the calibration points with no MDH error (the library's
``calibrate_tracker`` with no parameters), and :attr:`TrackerPoints.model` says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session

from app.models import MeasurementSession, Robot
from app.recalibration.uploaded import held_out
from app.robots import repository as robots
from app.robots.kinematics import library_robot
from app.sessions.service import TRACKER_SOURCE, uploaded_document
from multical.identify.tracker import calibrate_tracker, tracker_predictor
from multical.kinematics.transforms import apply_T
from multical.measurement.errors import InputError
from multical.measurement.tracker import parse_tracker

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class TrackerPoints:
    """session_id : the tracker session; version_id, version : the version whose model is
    drawn (None: the nominal model); model : what the prediction is, for the legend and the
    label; measured_base_mm, predicted_base_mm : (n, 3) base frame, mm; held_out : (n,) True
    for the validation's held-out readings; T_base_I : (4, 4) the instrument frame used, mm."""

    session_id: int
    version_id: int | None
    version: int | None
    model: str
    measured_base_mm: F64
    predicted_base_mm: F64
    held_out: NDArray[np.bool_]
    T_base_I: F64
    kind: str = "tracker"
    """``constraints``: a point-constraint session (:mod:`app.viewer.constraint_points`):
    ``measured_base_mm`` is each reading's socket as the model fitted it, ``T_base_I`` the
    identity."""

    @property
    def anchor_base_mm(self) -> F64:
        """(n, 3) where a reading is drawn, mm: a tracker's measured point, a point
        constraint's predicted ball centre (its socket is shared by many readings)."""
        return self.predicted_base_mm if self.kind == "constraints" else self.measured_base_mm

    @property
    def sockets_base_mm(self) -> F64:
        """(m, 3) the distinct fitted sockets of a point-constraint session, mm (none for a
        tracker session)."""
        if self.kind != "constraints":
            return np.zeros((0, 3))
        return np.asarray(np.unique(self.measured_base_mm.round(9), axis=0), dtype=float)

    @property
    def residual_base_mm(self) -> F64:
        """(n, 3) measured - model prediction, base frame, mm."""
        return np.asarray(self.measured_base_mm - self.predicted_base_mm, dtype=float)

    @property
    def residual_mm(self) -> F64:
        """(n,) |measured - model prediction|, mm."""
        return np.asarray(np.linalg.norm(self.residual_base_mm, axis=1), dtype=float)

    def _stat(self, out: bool, how: str) -> float | None:
        r = self.residual_mm[self.held_out == out]
        if not len(r):
            return None
        return float(r.mean() if how == "mean" else r.max())

    @property
    def n_held_out(self) -> int:
        return int(self.held_out.sum())

    @property
    def n_calibration(self) -> int:
        return int((~self.held_out).sum())

    @property
    def held_out_mean_mm(self) -> float | None:
        return self._stat(True, "mean")

    @property
    def held_out_max_mm(self) -> float | None:
        return self._stat(True, "max")

    @property
    def calibration_mean_mm(self) -> float | None:
        return self._stat(False, "mean")

    @property
    def calibration_max_mm(self) -> float | None:
        return self._stat(False, "max")

    @property
    def max_mm(self) -> float | None:
        r = self.residual_mm
        return float(r.max()) if len(r) else None


def load(db: Session, robot: Robot, ms: MeasurementSession) -> TrackerPoints | None:
    """The session's points (None: not a tracker session); InputError when its document or
    the version's tracker result cannot be read, or the nominal fit fails."""
    if ms.source != TRACKER_SOURCE:
        return None
    session = parse_tracker(uploaded_document(ms), library_robot(robot))
    kept, out = held_out(session.n_readings)
    mask = np.zeros(session.n_readings, dtype=bool)
    mask[out] = True
    version = robots.version_of_session(db, ms.id)
    version_id: int | None
    number: int | None
    doc = (version.result or {}).get("tracker_result") if version is not None else None
    if version is not None and doc is not None:
        predict = tracker_predictor(doc, "tracker_result")
        T_base_I = np.asarray(doc["T_base_I"], dtype=float).reshape(4, 4)
        predicted_I = predict(session.joints_rad)
        model = f"{version.status} v{version.version} (made from this session)"
        version_id, number = version.id, version.version
    else:
        try:
            fit = calibrate_tracker(session.subset(kept), parameters=[])
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise InputError("tracker", f"the nominal model cannot be fitted ({exc})") from None
        T_base_I = np.asarray(fit.T_base_I, dtype=float)
        predicted_I = fit.predict_I_mm(session.joints_rad)
        model = "nominal model (no version from this session yet)"
        version_id = number = None
    return TrackerPoints(
        session_id=ms.id,
        version_id=version_id,
        version=number,
        model=model,
        measured_base_mm=apply_T(T_base_I, session.points_I_mm),
        predicted_base_mm=apply_T(T_base_I, predicted_I),
        held_out=mask,
        T_base_I=T_base_I,
    )
