"""The plant's equipment for admins: cells, robots (model, thresholds, check schedule), rods,
fixtures and the stored robot models (versioned descriptions: a preset, a multical.robot/1
file or a URDF). Like every page it only reads; each form is a call to the same REST API the
CLI uses (``POST/PATCH/DELETE /api/v1/cells|robots|rods|fixtures|schedules``,
``POST /api/v1/robot-models``)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.dashboard.context import PageUser
from app.dashboard.render import templates
from app.deps import SessionDep
from app.models import Cell, Fixture, Robot, RobotModel, Rod, Schedule
from app.robots.schemas import RobotCreate
from multical.robots.presets import PRESETS

router = APIRouter()
# the form's hint for a cell without a fixture: the format, not numbers a cell could keep by
# mistake (this cell's positions are measured on its own fixture)
FIXTURE_PLACEHOLDER = "[[x1, y1, z1], ..., [x5, y5, z5]]: five rows in W, mm, measured on this cell"


def plant(db: Session) -> dict[str, Any]:
    cells = list(db.scalars(select(Cell).order_by(Cell.name)))
    all_robots = list(db.scalars(select(Robot).order_by(Robot.name)))
    robots = {r.cell_id: r for r in all_robots}
    stored = list(
        db.scalars(select(RobotModel).order_by(RobotModel.name, RobotModel.version.desc()))
    )
    used_by: dict[int, list[str]] = {}
    for r in all_robots:
        if r.robot_model_id is not None:
            used_by.setdefault(r.robot_model_id, []).append(r.name)
    rods = {r.cell_id: r for r in db.scalars(select(Rod).where(Rod.is_current))}
    fixtures = {f.cell_id: f for f in db.scalars(select(Fixture).where(Fixture.is_current))}
    schedules = {
        s.robot_id: s for s in db.scalars(select(Schedule).where(Schedule.kind == "check"))
    }
    listed = [
        {
            "id": m.id,
            "name": m.name,
            "version": m.version,
            "source_kind": m.source_kind,
            "n_joints": len(m.description.get("mdh", [])),  # as the API counts them
            "created_at": m.created_at,
            "used_by": used_by.get(m.id, []),
        }
        for m in stored
    ]
    return {
        "cells": cells,
        "robots": robots,
        "rods": rods,
        "fixtures": fixtures,
        "schedules": schedules,
        "models": sorted(PRESETS),
        "default_model": RobotCreate.model_fields["model"].default,  # the API's default
        "robot_models": listed,
        "model_of": {m["id"]: m for m in listed},
        "fixture_placeholder": FIXTURE_PLACEHOLDER,
    }


@router.get("/admin/plant", response_class=HTMLResponse)
def plant_page(request: Request, db: SessionDep, user: PageUser) -> Response:
    if user is None:
        return RedirectResponse("/login?next=/admin/plant", status_code=303)
    if user.role != "admin":
        return templates.TemplateResponse(request, "forbidden.html", {"user": user})
    return templates.TemplateResponse(
        request, "admin_plant.html", {"user": user, "can_operate": True, **plant(db)}
    )
