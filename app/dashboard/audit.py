"""The audit page for admins (``/admin/audit``): the audit log (app/audit.py) newest first, a
page at a time (app/pagination.py), filtered by who, what, which robot and which UTC days.

An entry names the row it changed (``entity_type``, ``entity_id``); "which robot" is the
robot itself or a row of it: its parameter versions, recalibrations and alarms. Rows deleted
since (a deleted robot takes its versions with it) are matched by the entry's own
``details.robot_id`` when it recorded one.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from sqlalchemy import Select, and_, or_, select
from sqlalchemy.orm import Session

from app.dashboard import lists, queries
from app.dashboard.context import PageUser
from app.dashboard.filters import PAGE_SIZE, ListQuery
from app.dashboard.render import templates
from app.deps import SessionDep
from app.models import Alarm, AuditEntry, ParameterVersion, Recalibration, Robot
from app.pagination import paginate

router = APIRouter()
TASK = "task"  # the user filter's value for entries no person made (a task, the CLI)
# the tables whose rows belong to one robot, by the audit log's entity type
ROBOT_ROWS: dict[str, Any] = {
    "parameter_version": ParameterVersion,
    "recalibration": Recalibration,
    "alarm": Alarm,
}


def _int(v: str | None) -> int | None:
    return int(v) if v and v.isascii() and v.isdigit() and len(v) < 12 else None


@dataclass(frozen=True)
class AuditQuery(ListQuery):
    """user: a user id, or ``TASK``; action: exactly; robot_id; since/until: UTC days."""

    user: str | None = None
    action: str | None = None
    robot_id: int | None = None

    @classmethod
    def parse(cls, q: Mapping[str, str]) -> AuditQuery:
        base = cls.fields(q)
        base.update(cell_id=None, kind=None)
        user = q.get("user") or None
        if user is not None and user != TASK and _int(user) is None:
            user = None
        return cls(**base, user=user, action=q.get("action") or None,  # type: ignore[arg-type]
                   robot_id=_int(q.get("robot_id")))  # fmt: skip

    @property
    def filtered(self) -> bool:
        return any((self.user, self.action, self.robot_id, self.since, self.until))


def _of_robot(robot_id: int) -> Any:
    """The entries about a robot or one of its rows."""
    parts = [and_(AuditEntry.entity_type == "robot", AuditEntry.entity_id == robot_id)]
    for entity, table in ROBOT_ROWS.items():
        rows = select(table.id).where(table.robot_id == robot_id)
        parts.append(and_(AuditEntry.entity_type == entity, AuditEntry.entity_id.in_(rows)))
    return or_(*parts, AuditEntry.details["robot_id"].as_integer() == robot_id)


def audit_select(q: AuditQuery) -> Select[Any]:
    stmt = select(AuditEntry).order_by(AuditEntry.at.desc(), AuditEntry.id.desc())
    if q.user == TASK:
        stmt = stmt.where(AuditEntry.actor_user_id.is_(None))
    elif q.user is not None:
        stmt = stmt.where(AuditEntry.actor_user_id == int(q.user))
    if q.action:
        stmt = stmt.where(AuditEntry.action == q.action)
    if q.robot_id is not None:
        stmt = stmt.where(_of_robot(q.robot_id))
    lo, hi = q.window
    if lo is not None:
        stmt = stmt.where(AuditEntry.at >= lo)
    if hi is not None:
        stmt = stmt.where(AuditEntry.at < hi)
    return stmt


def audit_page(db: Session, q: AuditQuery) -> lists.Page[AuditEntry]:
    out = paginate(db, audit_select(q), PAGE_SIZE, q.offset)
    return lists.Page(out["items"], int(out["total"]), out["offset"], out["limit"])


def actions(db: Session) -> list[str]:
    return list(db.scalars(select(AuditEntry.action).distinct().order_by(AuditEntry.action)))


def robots_of(db: Session, entries: list[AuditEntry]) -> dict[int, int]:
    """Entry id -> the robot it is about (where one is known)."""
    out: dict[int, int] = {}
    wanted: dict[str, set[int]] = {}
    for e in entries:
        if e.entity_type == "robot" and e.entity_id is not None:
            out[e.id] = e.entity_id
        elif isinstance(e.details.get("robot_id"), int):
            out[e.id] = int(e.details["robot_id"])
        elif e.entity_type in ROBOT_ROWS and e.entity_id is not None:
            wanted.setdefault(e.entity_type, set()).add(e.entity_id)
    owner: dict[tuple[str, int], int] = {}
    for entity, ids in wanted.items():
        table = ROBOT_ROWS[entity]
        for row_id, robot_id in db.execute(
            select(table.id, table.robot_id).where(table.id.in_(ids))
        ):
            if robot_id is not None:
                owner[(entity, int(row_id))] = int(robot_id)
    for e in entries:
        if e.id not in out and e.entity_id is not None:
            found = owner.get((e.entity_type, e.entity_id))
            if found is not None:
                out[e.id] = found
    return out


def entity_link(entity_type: str, entity_id: int | None, robots: Mapping[int, str]) -> str | None:
    """Where a row of the entry lives in the dashboard (None: no page of its own, or a robot
    deleted since: ``robots`` are the ones there are)."""
    if entity_id is None or (entity_type == "robot" and entity_id not in robots):
        return None
    return {
        "robot": f"/robots/{entity_id}",
        "recalibration": f"/jobs/{entity_id}",
        "session": f"/sessions/{entity_id}",
    }.get(entity_type)


@router.get("/admin/audit", response_class=HTMLResponse)
def audit_log_page(request: Request, db: SessionDep, user: PageUser) -> Response:
    if user is None:
        return RedirectResponse(f"/login?next={request.url.path}", status_code=303)
    if user.role != "admin":
        return templates.TemplateResponse(request, "forbidden.html", {"user": user})
    q = AuditQuery.parse(request.query_params)
    page = audit_page(db, q)
    robots = {r.id: r.name for r in db.scalars(select(Robot).order_by(Robot.name))}
    return templates.TemplateResponse(
        request,
        "audit.html",
        {
            "user": user,
            "can_operate": True,
            "page": page,
            "q": q,
            "names": queries.usernames(db),
            "users": queries.users(db),
            "actions": actions(db),
            "robots": robots,
            "robot_of": robots_of(db, page.items),
            "link": entity_link,
            "task": TASK,
        },
    )
