"""The plant's equipment for admins: cells, robots (model, thresholds, check schedule), rods
and fixtures. Like every page it only reads; each form is a call to the same REST API the
CLI uses (``POST/PATCH/DELETE /api/v1/cells|robots|rods|fixtures|schedules``)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.dashboard.context import PageUser
from app.dashboard.render import templates
from app.deps import SessionDep
from app.models import Cell, Fixture, Robot, Rod, Schedule
from multical.robots.presets import PRESETS

router = APIRouter()


def plant(db: Session) -> dict[str, Any]:
    cells = list(db.scalars(select(Cell).order_by(Cell.name)))
    robots = {r.cell_id: r for r in db.scalars(select(Robot))}
    rods = {r.cell_id: r for r in db.scalars(select(Rod).where(Rod.is_current))}
    fixtures = {f.cell_id: f for f in db.scalars(select(Fixture).where(Fixture.is_current))}
    schedules = {
        s.robot_id: s for s in db.scalars(select(Schedule).where(Schedule.kind == "check"))
    }
    return {
        "cells": cells,
        "robots": robots,
        "rods": rods,
        "fixtures": fixtures,
        "schedules": schedules,
        "models": sorted(PRESETS),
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
