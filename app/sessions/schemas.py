"""Measurement sessions and readings on the wire."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import Field

from app.schemas import ORM, BodyId, Strict

SessionKind = Literal["check", "calibration", "validation"]


class SessionUpload(Strict):
    cell_id: BodyId
    kind: SessionKind = "calibration"
    session: dict[str, Any] = Field(description="a multical.session/1 document")
    note: str = Field("", max_length=1000)


class SessionOut(ORM):
    id: int
    cell_id: int
    robot_id: int
    rod_id: int | None
    fixture_id: int | None
    kind: SessionKind
    source: str
    note: str
    created_at: dt.datetime
    n_readings: int = 0
    n_points: int | None = Field(
        None, description="an uploaded tracker session's points (it has no device readings)"
    )
    n_constraints: int | None = Field(
        None,
        description="an uploaded point-constraint session's readings over all its placements "
        "(it has no device readings)",
    )


class ReadingOut(ORM):
    id: int
    session_id: int
    job_id: int | None
    target_id: int | None
    position: int
    joints_deg: list[float]
    displacement_mm: list[float]
    measured_at: dt.datetime | None
    received_at: dt.datetime
