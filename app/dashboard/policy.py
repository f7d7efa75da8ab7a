"""What the robot page says about its plant policy and its versions: who set each level and
when (from the audit log), and what a rollback to each superseded version returns to."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Any

from sqlalchemy.orm import Session

from app import audit
from app.models import ParameterVersion, Robot
from app.recalibration import rollback
from app.recalibration.schemas import RollbackOut

LEVELS = (("warning_level_mm", "warning"), ("alarm_level_mm", "alarm"))


@dataclass(frozen=True)
class LevelChange:
    at: dt.datetime
    by: str
    text: str  # "warning 0.300 -> 0.250 mm; alarm 0.500 mm (unchanged)"
    reason: str | None


def _mm(v: Any) -> str:
    return f"{float(v):.3f}"


def level_changes(db: Session, robot: Robot, limit: int = 10) -> list[LevelChange]:
    """The robot's level settings, newest first: each admin's change, and its creation."""
    out = []
    entries = audit.entries(db, "robot", robot.id, ["robot.update", "robot.create"], 50)
    for entry, name in entries:
        d = entry.details or {}
        if entry.action == "robot.create":
            text = "set at creation: " + ", ".join(
                f"{label} {_mm(d[key])} mm" for key, label in LEVELS if key in d
            )
        else:
            changes = d.get("changes") or {}
            parts = [
                f"{label} {_mm(changes[key]['old'])} → {_mm(changes[key]['new'])} mm"
                for key, label in LEVELS
                if key in changes
            ]
            if not parts:
                continue  # a rename
            text = "; ".join(parts)
        out.append(LevelChange(entry.at, name or "a deleted user", text, d.get("reason")))
        if len(out) == limit:
            break
    return out


def rollbacks(db: Session, versions: list[ParameterVersion]) -> dict[int, RollbackOut]:
    """What rolling back to each superseded version returns to (its age, the drift since)."""
    return {v.id: rollback.preview(db, v) for v in versions if v.status == "superseded"}
