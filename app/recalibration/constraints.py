"""Point-constraint sessions through the approval gate. Never commits.

An uploaded ``multical.session/2`` document with a ``constraints`` block (the ball on the
tool seated in the sockets of a passive fixture set down at several placements, the joints
read from the encoders; :mod:`multical.measurement.constraints`) yields a candidate
parameter version that is validated, judged and approved as a tracker session's, on the path
every uploaded session takes (:mod:`app.recalibration.uploaded`):

    upload (POST /api/v1/robots/{robot_id}/constraint-sessions) ──> solving
      ──(solve task: the setting chosen by cross-validation on the kept readings, the
         identification with it, the held-out readings scored, the verdict recorded)──>
      awaiting_approval ──(approve, through the gate)──> active

The row is a ``recalibrations`` row with ``plan["format"] == CONSTRAINTS_FORMAT``.

**The split.** Within each placement's socket (its readings in the document's order), every
``HOLD_OUT_EVERY``-th reading is held out (:func:`app.recalibration.uploaded.
held_out_within`), so every socket of every placement keeps readings to identify and its
socket line is fitted from them. ``held_out_readings`` counts the readings in the document's
order over all placements. The upload is refused (422, ``body.constraints.placements``) when
nothing would be held out, or when a socket would keep fewer than ``MIN_KEPT_PER_SOCKET``
readings (the cross-validation needs 2 folds of each).

**The setting** (:data:`multical.identify.constraint_selection.SETTINGS`: plain, Huber
weights, ridges toward nominal) is chosen as ``multical calibrate`` chooses it: joint-space
cross-validation (each placement's socket's readings clustered in joint space, a fold holds
out one cluster of each; ``N_FOLDS`` folds, fewer when a socket keeps fewer readings), the
score averaged over ``SEEDS``, on the **kept** readings only: the held-out readings never
influence the choice. The 8 settings x 5 seeds x 5 folds are 200 fits: about 10 s for the
real Gen3 lite's ``front`` placement (43 kept readings) on one core, 16 s for its three
placements (107); docs/realdata.md. The choice (chosen, scores_mm per setting, folds,
n_folds, seeds) is kept in the validation (``selection``) and the result
(``constraints_setting``).

**The validation** is the held-out readings: ``after``, the distance, mm, of the candidate's
predicted ball centre at each reading's joints from its socket as the candidate fitted it
(the placement's socket line from the kept readings); ``before``, the robot's active version
(else its nominal model) with only the ball offset and the placements fitted on the same
kept readings (no MDH error), scored the same way. The gate judges ``after_max_mm`` against
the robot's warning level.

**The candidate** is the ``multical.result/1`` of :func:`app.recalibration.uploaded.
as_result`; the point-constraint identification itself (``multical.constraints-result/1``,
with its standard errors, the ball offset and the placements' socket lines) is kept in it as
``constraints_result``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, replace
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from app.errors import ProblemError
from app.models import Recalibration, Robot, User
from app.queue import Queue
from app.recalibration import uploaded
from app.recalibration.service import CONSTRAINTS_FORMAT
from app.recalibration.uploaded import HOLD_OUT_EVERY, Failed, Inputs, Solved, held_out_within
from app.sessions.service import CONSTRAINTS_SOURCE
from multical.identify.constraint_selection import SETTINGS, select_setting
from multical.identify.constraints import ConstraintResult, calibrate_constraints
from multical.measurement.constraints import ConstraintSession, parse_constraints
from multical.measurement.errors import InputError
from multical.robots.model import Robot as LibraryRobot

ConstraintInputs = Inputs[ConstraintSession]
Step = Callable[[int, int], None]
"""A solve's progress: (steps done, steps in all)."""
N_FOLDS = 5
SEEDS = (0, 1, 2, 3, 4)
"""The cross-validation of the setting, as ``multical calibrate`` runs it (module doc)."""
MIN_KEPT_PER_SOCKET = 3
"""A socket's kept readings: the cross-validation's 2 folds each leave 2 to train on."""


def split(session: ConstraintSession) -> tuple[list[int], list[int]]:
    """(kept, held out) reading indices: every 4th of each placement's socket (module doc)."""
    groups = list(zip(session.placement_index.tolist(), session.socket_index.tolist(), strict=True))
    return held_out_within(groups)


def n_folds(kept: ConstraintSession) -> int:
    """The cross-validation's folds on the kept readings: ``N_FOLDS``, fewer when a socket
    keeps fewer readings (every fold leaves some of each to train on)."""
    counts = [
        int(np.sum((kept.placement_index == j) & (kept.socket_index == k)))
        for j in range(len(kept.placements))
        for k in np.unique(kept.socket_index[kept.placement_index == j])
    ]
    return min(N_FOLDS, min(counts) - 1)


def _kept_document(doc: dict[str, Any], session: ConstraintSession) -> dict[str, Any]:
    kept = set(split(session)[0])
    groups, i = [], 0
    for g in doc["constraints"]["placements"]:
        readings = []
        for r in g["readings"]:
            if i in kept:
                readings.append(r)
            i += 1
        groups.append({**g, "readings": readings})
    return {**doc, "constraints": {**doc["constraints"], "placements": groups}}


def parse(doc: dict[str, Any], robot: LibraryRobot, model: str) -> ConstraintSession:
    """The library's validation of a point-constraint session for a robot of ``model`` (its
    own nominal flange table, not the document's), with enough readings kept after the
    split for the identification and the setting's cross-validation; a ProblemError 422
    naming the field otherwise."""
    uploaded.check_document(doc, "constraints", "point constraints", model)
    try:
        session = parse_constraints(doc, robot)
    except InputError as exc:
        raise uploaded.problem(exc) from None
    field = "body.constraints.placements"
    after = f"after every {HOLD_OUT_EVERY}th reading of each placement's socket is held out"
    _, out = split(session)
    try:  # the same checks on what identifies
        kept_session = parse_constraints(_kept_document(doc, session), robot)
    except InputError as exc:
        raise ProblemError(422, f"{exc.reason} — {after}", field=field) from None
    if not out:
        raise ProblemError(
            422,
            f"no reading is held out for the validation: every {HOLD_OUT_EVERY}th reading of "
            f"each placement's socket is, and no socket has {HOLD_OUT_EVERY}; give at least "
            f"{HOLD_OUT_EVERY} readings in a socket",
            field=field,
        )
    if n_folds(kept_session) < 2:
        raise ProblemError(
            422,
            f"a placement's socket keeps fewer than {MIN_KEPT_PER_SOCKET} readings {after}; "
            "the setting's cross-validation needs at least that many in each: give at least "
            f"{MIN_KEPT_PER_SOCKET} readings per socket",
            field=field,
        )
    return session


def _plan(session: ConstraintSession) -> dict[str, Any]:
    kept, out = split(session)
    return {
        "format": CONSTRAINTS_FORMAT,
        "n_readings": session.n_readings,
        "n_identify": len(kept),
        "n_held_out": len(out),
        "placements": list(session.placements),
        "sockets_x_mm": session.sockets_x_mm.tolist(),
        "settings": list(SETTINGS),
        "n_folds": n_folds(session.subset(kept)),
        "seeds": list(SEEDS),
    }


def upload(
    db: Session, queue: Queue | None, robot: Robot, doc: dict[str, Any], note: str, actor: User
) -> Recalibration:
    """Store the session (validated) and the recalibration that identifies it on the task
    queue (:func:`app.recalibration.uploaded.upload`: its 409s)."""
    return uploaded.upload(db, queue, robot, doc, note, actor, CONSTRAINTS_SOURCE, parse, _plan)


# -- the task -------------------------------------------------------------------------------


def inputs(db: Session, recal: Recalibration) -> ConstraintInputs | None:
    return uploaded.inputs(db, recal, parse_constraints)


def distances_mm(res: ConstraintResult, readings: ConstraintSession) -> np.ndarray:
    """(n,) mm: each reading's predicted ball centre from its socket, both as ``res``
    fitted them (base frame); ``readings``' placements are among ``res``'s."""
    d = np.empty(readings.n_readings)
    for j, name in enumerate(readings.placements):
        rows = np.flatnonzero(readings.placement_index == j)
        pred = res.predict_base_mm(readings.joints_rad[rows])
        d[rows] = np.linalg.norm(
            pred - res.socket_base_mm(name, readings.socket_index[rows]), axis=1
        )
    return d


def solve(inputs: ConstraintInputs, on_step: Step | None = None) -> Solved | Failed:
    """Choose the setting on the kept readings, identify with it, score the candidate and
    the version before it on the held-out ones (module doc). Pure: no session; ``on_step``
    (done, total) is called after each setting's score on one seed's folds (the job's
    progress: ``len(SETTINGS) * len(SEEDS)`` steps)."""
    s = inputs.session
    kept, out = split(s)
    train, test = s.subset(kept), s.subset(out)
    total, done = len(SETTINGS) * len(SEEDS), [0]

    def scored() -> None:
        done[0] += 1
        if on_step is not None:
            on_step(done[0], total)

    try:
        sel = select_setting(train, SETTINGS, folds="joint-space", n_folds=n_folds(train),
                             seeds=SEEDS, on_score=scored)  # fmt: skip
        res = calibrate_constraints(train, **SETTINGS[sel.chosen])
        base = replace(train, robot=train.robot.with_mdh(inputs.before_mdh))
        before = calibrate_constraints(base, parameters=[])
        selection = {**asdict(sel), "seeds": list(sel.seeds), "setting": SETTINGS[sel.chosen]}
        ident = uploaded.Identified(
            res.robot, res.nominal, res.errors, res.identifiability, res.residual_base_mm,
            len(res.identified), res.success, res.message, res.iterations, res.warnings,
            "identified from point constraints: T_base_W (the MultiCal device frame) is "
            "carried over from the active version, not identified; the ball's offset, the "
            "placements and the standard errors are in constraints_result",
        )  # fmt: skip
        doc = uploaded.as_result(ident, inputs.rod, inputs.T_base_W, len(kept),
                                 {"source": "constraints", "setting": sel.chosen})  # fmt: skip
        doc["constraints_result"] = res.to_dict()
        doc["constraints_setting"] = selection
    except (InputError, ValueError, np.linalg.LinAlgError) as exc:
        return Failed(f"identification failed: {exc}")
    if not (res.success and math.isfinite(float(np.sum(res.residual_base_mm)))):
        return Failed(f"identification failed: {res.message}")
    validation = {
        "method": f"held-out point constraints: every {HOLD_OUT_EVERY}th reading of each "
        "placement's socket (used neither by the identification nor by the choice of its "
        "setting), each scored by the distance of the model's predicted ball centre from its "
        "socket as the model fitted it on the kept readings, mm, in the robot base",
        "held_out_readings": out,
        "n_readings": len(kept),
        "n_held_out": len(out),
        **uploaded.fit_stats(res.residual_base_mm),
        "targets_deg": np.rad2deg(test.joints_rad).round(6).tolist(),
        "selection": selection,
        **uploaded.stats("after", distances_mm(res, test)),
        **uploaded.stats("before", distances_mm(before, test)),
    }
    return Solved(doc, validation)
