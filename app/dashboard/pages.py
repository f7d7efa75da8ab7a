"""The page routes. Each reads (never writes) and renders; without a live login session a
page redirects to /login. Writes happen in the browser, through the REST API (static/app.js).

The pages are mounted (see :mod:`app.dashboard.mount`), not included as API routes: they
answer browsers with HTML and redirects, not problem+json, and stay out of the OpenAPI.
"""

from __future__ import annotations

from typing import Any
from urllib.parse import quote

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from sqlalchemy import select
from sqlalchemy.orm import Session

from app import clock
from app.auth.redirects import same_origin_path
from app.dashboard import context, lists, policy, queries, svg
from app.dashboard.context import PageUser
from app.dashboard.filters import AlarmQuery, JobQuery, SessionQuery
from app.dashboard.outlook import outlook
from app.dashboard.production import production_figures
from app.dashboard.render import templates
from app.deps import SessionDep, get_settings
from app.models import MeasurementSession, Recalibration, Robot, User
from app.monitoring.service import trend
from app.programs import service as programs
from app.recalibration import rollback, uploaded
from app.recalibration import service as recalibration
from app.viewer import program_targets
from multical.compensation.programs import MAX_JOINT_CHANGE_DEG

router = APIRouter()


def _login(request: Request) -> RedirectResponse:
    target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
    return RedirectResponse(f"/login?next={quote(target)}", status_code=303)


def _render(request: Request, name: str, user: User, **context: Any) -> HTMLResponse:
    return templates.TemplateResponse(
        request, name, {"user": user, "can_operate": user.role != "viewer", **context}
    )


def _not_found(request: Request, user: User, what: str) -> HTMLResponse:
    response = _render(request, "notfound.html", user, what=what)
    response.status_code = 404
    return response


@router.get("/login", response_class=HTMLResponse)
def login_page(request: Request, user: PageUser, next: str = "/") -> Response:
    safe_next = same_origin_path(next)
    if user is not None:
        return RedirectResponse(safe_next, status_code=303)
    return templates.TemplateResponse(request, "login.html", {"user": None, "next": safe_next})


@router.get("/", response_class=HTMLResponse)
def fleet_page(request: Request, db: SessionDep, user: PageUser) -> Response:
    if user is None:
        return _login(request)
    return _render(request, "fleet.html", user, **context.fleet(db, get_settings(request)))


@router.get("/robots/{robot_id}", response_class=HTMLResponse)
def robot_page(request: Request, robot_id: int, db: SessionDep, user: PageUser) -> Response:
    if user is None:
        return _login(request)
    robot = db.get(Robot, robot_id)
    if robot is None:
        return _not_found(request, user, f"robot {robot_id}")

    t = trend(db, robot)
    cq = SessionQuery.parse(request.query_params)  # the check history's page and days
    now = clock.now()
    forecast = t.get("forecast")
    chart = svg.trend(
        t["times"],
        t["robot_drift_mm"],
        device_mm=t["device_offset_mm"],
        warning_mm=robot.warning_level_mm,
        alarm_mm=robot.alarm_level_mm,
        now=now,
        forecast_slope_mm_per_day=forecast["slope_mm_per_day"] if forecast else None,
    )
    versions = queries.versions(db, robot_id)
    active = next((v for v in versions if v.status == "active"), None)
    recalibrations = queries.recalibrations(db, robot_id, limit=10)
    rolled_back: dict[int | None, Recalibration] = {}
    for r in recalibrations:  # newest first: a version's latest rollback
        if r.kind == "rollback" and r.state in ("active", "superseded"):
            rolled_back.setdefault(r.candidate_version_id, r)
    programs_total, program_rows = programs.programs_of(db, robot_id, limit=20)
    return _render(
        request,
        "robot.html",
        user,
        is_admin=user.role == "admin",
        level_changes=policy.level_changes(db, robot),
        rollbacks=policy.rollbacks(db, versions),
        **context.robot_status(db, robot, get_settings(request)),
        chart=chart,
        forecast=forecast,
        outlook=outlook(forecast, t["robot_drift_mm"], robot, now),
        checks=lists.checks(db, robot_id, cq),
        cq=cq,
        versions=versions,
        active=active,
        std_errors=queries.std_errors(active),
        production=production_figures(active),
        names=queries.usernames(db),
        schedules=queries.schedules(db, robot_id),
        recalibrations=recalibrations,
        rolled_back=rolled_back,
        programs=program_rows,
        corrections=program_targets.summaries(db, [p.id for p in program_rows]),
        programs_total=programs_total,
        default_joint_change_deg=MAX_JOINT_CHANGE_DEG,
    )


@router.get("/alarms", response_class=HTMLResponse)
def alarms_page(request: Request, db: SessionDep, user: PageUser) -> Response:
    if user is None:
        return _login(request)
    q = AlarmQuery.parse(request.query_params)
    return _render(
        request, "alarms.html", user, cell_list=queries.cells(db), **context.alarms(db, user, q)
    )


def _robot_names(db: Session) -> dict[int, str]:
    return {r.id: r.name for r in db.scalars(select(Robot))}


@router.get("/jobs", response_class=HTMLResponse)
def jobs_page(request: Request, db: SessionDep, user: PageUser) -> Response:
    if user is None:
        return _login(request)
    q = JobQuery.parse(request.query_params)
    recs = lists.recalibrations(db, JobQuery(cell_id=q.cell_id))
    return _render(
        request,
        "jobs.html",
        user,
        recalibrations=[(r, recalibration.positions_progress(r)) for r in recs.items],
        jobs=lists.jobs(db, q),
        routine_total=lists.routine_count(db),
        q=q,
        cell_list=queries.cells(db),
        robots=_robot_names(db),
    )


def _uploaded_words(rec: Recalibration) -> recalibration.UploadedWords | None:
    """What the job page says of an uploaded session's job (None: the device's)."""
    kind = recalibration.uploaded_kind(rec)
    return None if kind is None else recalibration.UPLOADED_WORDS[kind]


@router.get("/jobs/{recalibration_id}", response_class=HTMLResponse)
def job_page(request: Request, recalibration_id: int, db: SessionDep, user: PageUser) -> Response:
    if user is None:
        return _login(request)
    rec = db.get(Recalibration, recalibration_id)
    if rec is None:
        return _not_found(request, user, f"recalibration job {recalibration_id}")
    out = recalibration.describe(db, rec)  # the same words and verdict as the API
    errors_after = out.verdict.errors_after_mm if out.verdict else []
    candidate = rec.candidate_version
    return _render(
        request,
        "job.html",
        user,
        rec=rec,
        out=out,
        is_admin=user.role == "admin",
        uploaded_job=_uploaded_words(rec),
        robot=db.get(Robot, rec.robot_id),
        rb=rollback.preview(db, candidate, rec) if rec.kind == "rollback" and candidate else None,
        now=clock.now(),
        clock_rate=clock.rate(),
        histogram=svg.histogram(errors_after),
        device_alarms=context.device_alarms(db, rec.robot_id),
    )


@router.get("/sessions", response_class=HTMLResponse)
def sessions_page(request: Request, db: SessionDep, user: PageUser) -> Response:
    if user is None:
        return _login(request)
    q = SessionQuery.parse(request.query_params)
    return _render(
        request,
        "sessions.html",
        user,
        sessions=lists.sessions(db, q),
        q=q,
        cell_list=queries.cells(db),
        robots=_robot_names(db),
    )


@router.get("/sessions/{session_id}", response_class=HTMLResponse)
def session_page(request: Request, session_id: int, db: SessionDep, user: PageUser) -> Response:
    if user is None:
        return _login(request)
    ms = db.get(MeasurementSession, session_id)
    if ms is None:
        return _not_found(request, user, f"session {session_id}")
    return _render(
        request,
        "session.html",
        user,
        ms=ms,
        robot=db.get(Robot, ms.robot_id),
        readings=queries.readings(db, session_id),
        uploaded=uploaded.of_session(db, ms),
    )


@router.get("/admin/users", response_class=HTMLResponse)
def users_page(request: Request, db: SessionDep, user: PageUser) -> Response:
    if user is None:
        return _login(request)
    if user.role != "admin":
        return _render(request, "forbidden.html", user)
    return _render(request, "users.html", user, users=queries.users(db))


@router.get("/tokens", response_class=HTMLResponse)
def api_tokens_page(request: Request, db: SessionDep, user: PageUser) -> Response:
    """The user's own API tokens, and a form for a new one (its scope: full, or for an
    operator or admin programming, for an offline-programming system)."""
    if user is None:
        return _login(request)
    return _render(request, "api_tokens.html", user, tokens=queries.api_tokens(db, user.id))


@router.get("/admin/tokens", response_class=HTMLResponse)
def tokens_page(request: Request, db: SessionDep, user: PageUser) -> Response:
    if user is None:
        return _login(request)
    if user.role != "admin":
        return _render(request, "forbidden.html", user)
    return _render(
        request,
        "tokens.html",
        user,
        tokens=queries.gateway_tokens(db),
        cells=queries.cells(db),
    )
