"""A stored compensated program's targets as the 3D view and the robot page show them.

Per target, in the robot base frame, mm: the **nominal** point (where the program meant its
tool to go: the target as given) and the **compensated** point (what the stored program now
commands: the corrected target the controller is given), and the **correction**
``|compensated - nominal|`` of the position, mm. Both are read from the stored texts with the
library's own readers: a controller program's source and compensated text parsed by
:func:`multical.compensation.programs.parse_program` (the tool point
``T_base_frame @ T_frame_tool``, as written, so the compensated point is the program's own
rounded numbers), a target set's JSON as stored. A program whose joint targets were
compensated as nominal (``joint_targets="nominal"``) has them among its targets, in the text's
order: each one's tool point at the nominal model's forward kinematics (the flange table of
the version it was made for, the compensation's), of the joints as taught (nominal) and as
compensated (what the controller, keeping that model, now moves to). An unreachable target
(a target set's only: a controller program with one is refused, never stored) has no
compensated point and no correction (NaN). The max and mean are over the reachable targets;
the robot page's programs panel and the view's legend show the same numbers.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session

from app.models import CompensatedProgram, ParameterVersion
from app.programs import repository
from multical.compensation.programs import parse_joint_targets, parse_program
from multical.identify.result import load_result
from multical.kinematics.mdh import fk_pose
from multical.measurement.errors import InputError

F64 = NDArray[np.float64]
CONTROLLER_FORMATS = ("rapid", "krl", "urscript")


@dataclass(frozen=True)
class TargetPoints:
    """names : per target; nominal_base_mm, compensated_base_mm : (n, 3) base frame, mm
    (compensated NaN where unreachable); reachable : (n,)."""

    names: tuple[str, ...]
    nominal_base_mm: F64
    compensated_base_mm: F64
    reachable: NDArray[np.bool_]

    @property
    def correction_mm(self) -> F64:
        """(n,) |compensated - nominal|, mm (NaN where unreachable)."""
        return np.asarray(
            np.linalg.norm(self.compensated_base_mm - self.nominal_base_mm, axis=1), dtype=float
        )

    @property
    def n_unreachable(self) -> int:
        return int((~self.reachable).sum())

    @property
    def max_correction_mm(self) -> float | None:
        c = self.correction_mm[self.reachable]
        return float(c.max()) if len(c) else None

    @property
    def mean_correction_mm(self) -> float | None:
        c = self.correction_mm[self.reachable]
        return float(c.mean()) if len(c) else None


@dataclass(frozen=True)
class ProgramTargets:
    """A stored program (id, name, kind, the version number it was made for) and its targets."""

    program_id: int
    name: str
    kind: str
    version: int
    points: TargetPoints


@dataclass(frozen=True)
class Summary:
    """The robot page's per-program numbers: correction max and mean (mm, None: no reachable
    target) and the count of unreachable targets; ``problem``: why none (unreadable text)."""

    max_correction_mm: float | None
    mean_correction_mm: float | None
    n_unreachable: int
    problem: str | None = None


def _tool_points_base_mm(text: str, kind: str, nominal_mdh: F64 | None) -> tuple[list[str], F64]:
    """Every target's tool point in the text order: the Cartesian ones as written and, with
    ``nominal_mdh`` (joint targets compensated as nominal), the joint targets' at the nominal
    model's forward kinematics with their tool."""
    targets = parse_program(text, kind)  # type: ignore[arg-type]
    found = [(t.offset, t.name, (t.T_base_frame @ t.T_frame_tool)[:3, 3]) for t in targets]
    if nominal_mdh is not None:
        joints = parse_joint_targets(text, kind)  # type: ignore[arg-type]
        if joints:
            q = np.array([t.q_rad() for t in joints])
            tool = np.array([t.T_flange_tool for t in joints])
            p = (fk_pose(nominal_mdh, q) @ tool)[:, :3, 3]
            found += [(t.offset, t.name, pi) for t, pi in zip(joints, p, strict=True)]
    found.sort(key=lambda f: f[0])
    points = np.asarray([f[2] for f in found], dtype=float).reshape(-1, 3)
    return [f[1] for f in found], points


def _xyz(doc: dict[str, object]) -> list[float]:
    return [float(doc[k]) for k in ("x_mm", "y_mm", "z_mm")]  # type: ignore[arg-type]


def target_points(
    kind: str, source: str, compensated: str, nominal_mdh: F64 | None = None
) -> TargetPoints:
    """The targets of a stored program's texts (module doc); with ``nominal_mdh`` (the
    version's nominal flange table, for a program whose joint targets were compensated as
    nominal) its joint targets too. InputError when they cannot be read or do not pair up."""
    if kind in CONTROLLER_FORMATS:
        names, nominal = _tool_points_base_mm(source, kind, nominal_mdh)
        _, corrected = _tool_points_base_mm(compensated, kind, nominal_mdh)
        if corrected.shape != nominal.shape:
            raise InputError(
                "compensated", f"has {len(corrected)} targets; the source has {len(nominal)}"
            )
        reachable = np.ones(len(nominal), dtype=bool)
        return TargetPoints(tuple(names), nominal, corrected, reachable)
    if kind != "targets":
        raise InputError("kind", f"{kind!r} is not a program kind")
    try:
        given = json.loads(source)["targets"]
        answers = json.loads(compensated)
        nominal = np.array([_xyz(t) for t in given], dtype=float).reshape(-1, 3)
        reachable = np.array([bool(a["reachable"]) for a in answers], dtype=bool)
        corrected = np.array(
            [_xyz(a) if a["reachable"] else [np.nan] * 3 for a in answers], dtype=float
        ).reshape(-1, 3)
        labels = tuple(str(t.get("name") or f"target {i}") for i, t in enumerate(given, 1))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError("source", f"is not a stored target set ({exc})") from None
    if len(answers) != len(given):
        raise InputError("compensated", f"has {len(answers)} answers for {len(given)} targets")
    return TargetPoints(labels, nominal, corrected, reachable)


def load(db: Session, robot_id: int, program_id: int) -> ProgramTargets | None:
    """The robot's program ``program_id`` (None: no such program of this robot); InputError
    when its texts cannot be read."""
    found = repository.of_robot(db, robot_id, program_id)
    if found is None:
        return None
    program, version = found
    points = _points(db, program)
    return ProgramTargets(program.id, program.name, program.kind, version, points)


def _points(db: Session, program: CompensatedProgram) -> TargetPoints:
    nominal_mdh = None
    if program.joint_targets == "nominal":  # the model the compensation read them with
        made_for = db.get(ParameterVersion, program.parameter_version_id)
        if made_for is None:
            raise InputError("parameter_version_id", "the version it was made for is gone")
        nominal_mdh = load_result(made_for.result).nominal.mdh
    return target_points(program.kind, program.source, program.compensated, nominal_mdh)


def summaries(db: Session, program_ids: list[int]) -> dict[int, Summary]:
    """Per program its correction numbers (the robot page's programs panel)."""
    out = {}
    for pid in program_ids:
        program = db.get(CompensatedProgram, pid)
        if program is None:
            continue
        try:
            p = _points(db, program)
        except InputError as exc:
            out[pid] = Summary(None, None, 0, str(exc))
            continue
        out[pid] = Summary(p.max_correction_mm, p.mean_correction_mm, p.n_unreachable)
    return out
