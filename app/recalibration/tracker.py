"""Tracker sessions through the approval gate. Never commits.

An uploaded ``multical.session/2`` document with tracker points or poses (a laser tracker's
reflector, a 6-DoF probe; :mod:`multical.measurement.tracker`) yields a candidate parameter
version that is validated, judged and approved as a five-position recalibration's, on the
path every uploaded session takes (:mod:`app.recalibration.uploaded`: the states, the
store, the candidate's shape):

    upload (POST /api/v1/robots/{robot_id}/tracker-sessions) ──> solving
      ──(solve task)──> awaiting_approval ──(approve, through the gate)──> active

The row is a ``recalibrations`` row with ``plan["format"] == TRACKER_FORMAT`` (as the
adaptive policy marks its own), so the recovery sweep, the approval, the rejection, the
audit and the job page are the recalibration's.

**The split.** Reading i (0-based, in the document's order) is held out when
``i % HOLD_OUT_EVERY == HOLD_OUT_EVERY - 1``: every 4th reading (the 4th, 8th, ...); the
others identify (:func:`app.recalibration.uploaded.held_out`).

**The validation** is the held-out readings, scored without re-registration: ``after``, the
candidate's predicted target (its identified instrument frame and target) against each
measured point, mm (the norm, in the instrument frame); ``before``, the robot's active
version (else its nominal model) with only the instrument frame and the target fitted on the
same kept readings, scored on the same held-out ones. The approval gate judges
``after_max_mm`` against the robot's warning level as it judges a validation check, and the
verdict is recorded with those levels and numbers.

**The candidate** is the ``multical.result/1`` of :func:`app.recalibration.uploaded.
as_result`; the tracker identification itself (``multical.tracker-result/1``, with its
standard errors) is kept in it as ``tracker_result``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from app.errors import ProblemError
from app.models import Recalibration, Robot, User
from app.queue import Queue
from app.recalibration import uploaded
from app.recalibration.service import TRACKER_FORMAT
from app.recalibration.uploaded import HOLD_OUT_EVERY, Failed, Inputs, Solved, held_out
from app.sessions.service import TRACKER_SOURCE
from multical.identify.tracker import calibrate_tracker
from multical.measurement.errors import InputError
from multical.measurement.tracker import TrackerSession, parse_tracker
from multical.robots.model import Robot as LibraryRobot

TrackerInputs = Inputs[TrackerSession]


def parse(doc: dict[str, Any], robot: LibraryRobot, model: str) -> TrackerSession:
    """The library's validation of a tracker session for a robot of ``model`` (its own
    nominal flange table, not the document's), with enough readings kept after the
    split; a ProblemError 422 naming the field otherwise."""
    uploaded.check_document(doc, "tracker", "tracker points", model)
    try:
        session = parse_tracker(doc, robot)
    except InputError as exc:
        raise uploaded.problem(exc) from None
    points = doc["tracker"]["points"]
    kept, _ = held_out(len(points))
    try:  # the same checks, now only the count can fail
        parse_tracker({**doc, "tracker": {**doc["tracker"], "points": [points[i] for i in kept]}},
                      robot)  # fmt: skip
    except InputError as exc:
        raise ProblemError(
            422,
            f"{exc.reason} — after every {HOLD_OUT_EVERY}th point is held out for the "
            f"validation, {len(kept)} of {len(points)} identify",
            field="body.tracker.points",
        ) from None
    return session


def _plan(session: TrackerSession) -> dict[str, Any]:
    kept, out = held_out(session.n_readings)
    return {
        "format": TRACKER_FORMAT,
        "n_readings": session.n_readings,
        "n_identify": len(kept),
        "n_held_out": len(out),
        "poses": session.has_poses,
        "instrument": session.instrument,
    }


def upload(
    db: Session, queue: Queue | None, robot: Robot, doc: dict[str, Any], note: str, actor: User
) -> Recalibration:
    """Store the session (validated) and the recalibration that identifies it on the task
    queue (:func:`app.recalibration.uploaded.upload`: its 409s)."""
    return uploaded.upload(db, queue, robot, doc, note, actor, TRACKER_SOURCE, parse, _plan)


# -- the task -------------------------------------------------------------------------------


def inputs(db: Session, recal: Recalibration) -> TrackerInputs | None:
    return uploaded.inputs(db, recal, parse_tracker)


def _errors_mm(predicted_I_mm: np.ndarray, measured_I_mm: np.ndarray) -> np.ndarray:
    return np.asarray(np.linalg.norm(predicted_I_mm - measured_I_mm, axis=1))


def solve(inputs: TrackerInputs) -> Solved | Failed:
    """Identify on the kept readings; score the candidate and the version before it on the
    held-out ones (module doc). Pure: no session."""
    s = inputs.session
    kept, out = held_out(s.n_readings)
    train, test = s.subset(kept), s.subset(out)
    try:
        tres = calibrate_tracker(train)
        base = replace(train, robot=replace(train.robot, mdh=inputs.before_mdh))
        before = calibrate_tracker(base, parameters=[])
        ident = uploaded.Identified(
            tres.robot, tres.nominal, tres.errors, tres.identifiability, tres.residual_I_mm,
            tres.rank, tres.success, tres.message, tres.iterations, tres.warnings,
            "identified from tracker points: T_base_W (the MultiCal device frame) is carried "
            "over from the active version, not identified; the standard errors are in "
            "tracker_result",
        )  # fmt: skip
        doc = uploaded.as_result(ident, inputs.rod, inputs.T_base_W, len(kept),
                                 {"source": "tracker"})  # fmt: skip
        doc["tracker_result"] = tres.to_dict()
    except (InputError, ValueError, np.linalg.LinAlgError) as exc:
        return Failed(f"identification failed: {exc}")
    if not (tres.success and math.isfinite(float(np.sum(tres.residual_I_mm)))):
        return Failed(f"identification failed: {tres.message}")
    after_e = _errors_mm(tres.predict_I_mm(test.joints_rad), test.points_I_mm)
    before_e = _errors_mm(before.predict_I_mm(test.joints_rad), test.points_I_mm)
    fit = tres.residual_stats()
    validation = {
        "method": f"held-out tracker points: every {HOLD_OUT_EVERY}th reading of the session "
        "(not used by the identification), scored in the instrument frame without "
        "re-registration",
        "held_out_readings": out,
        "n_readings": len(kept),
        "n_held_out": len(out),
        "residual_rms_mm": fit["rms_mm"],
        "residual_mean_mm": fit["mean_mm"],
        "residual_max_mm": fit["max_mm"],
        "targets_deg": np.rad2deg(test.joints_rad).round(6).tolist(),
        **uploaded.stats("after", after_e),
        **uploaded.stats("before", before_e),
    }
    return Solved(doc, validation)
