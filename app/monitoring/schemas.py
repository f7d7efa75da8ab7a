"""Checks on the wire."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel

from app.schemas import ORM


class CheckOut(ORM):
    id: int
    job_id: int
    robot_id: int
    check_set_id: int
    evaluated_at: dt.datetime
    measured_at: dt.datetime  # when the cell measured it (its last reading)
    is_baseline: bool
    robot_drift_mm: float | None
    device_offset_mm: float | None
    tcp_error_max_mm: float | None
    spread_mm: float | None
    cause: str
    robot_level: str
    device_level: str


class CheckDetail(CheckOut):
    evaluation: dict[str, Any]


class CheckSetOut(ORM):
    id: int
    robot_id: int
    parameter_version_id: int
    position: int
    targets_deg: list[list[float]]
    has_baseline: bool
    o3_mm: float | None
    created_at: dt.datetime


class Forecast(BaseModel):
    slope_mm_per_day: float
    slope_sd_mm_per_day: float
    warning_at: dt.datetime | None
    alarm_at: dt.datetime | None
    n: int


class TrendOut(BaseModel):
    times: list[dt.datetime]
    robot_drift_mm: list[float]
    device_offset_mm: list[float | None]
    warning_mm: float
    alarm_mm: float
    forecast: Forecast | None


class MonitorStatus(BaseModel):
    robot_id: int
    robot_level: str
    device_level: str
    check_set: CheckSetOut | None
    next_due_at: dt.datetime | None
    overdue: bool
