"""The authorization matrix of the API: every operation (method + path) x every caller,
generated from the app's routes and the dependencies each route declares (``current_viewer``,
``current_operator``, ``current_admin``, ``gateway_cell``; ``current_reader`` and
``current_programmer``, which also take a programming token), and the finer rules a route
applies inside (``RULES_INSIDE``).

    python -m app.authmatrix > docs/authorization.md      (make authorization)

tests/app/test_authorization.py fails when the document and this output differ, and checks
every cell of the table with a real request carrying that caller's credentials.
"""

from __future__ import annotations

import sys
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.routing import APIRoute, iter_route_contexts

from app.auth.principal import ROLE_RANK
from app.deps import (
    current_admin,
    current_operator,
    current_programmer,
    current_reader,
    current_viewer,
    gateway_cell,
    operator_apart,
    programmer_apart,
)

NEEDS: dict[Callable[..., Any], str] = {
    current_viewer: "viewer",
    current_reader: "viewer",
    current_operator: "operator",
    current_programmer: "operator",
    operator_apart: "operator",
    programmer_apart: "operator",
    current_admin: "admin",
    gateway_cell: "gateway",
}
# the dependencies that also take a programming-scope API token
TAKE_PROGRAMMING = {current_reader, current_programmer, programmer_apart}
CALLERS = ("anonymous", "viewer", "operator", "admin", "programming", "gateway", "other gateway")
CALLER_TITLES = {
    "anonymous": "no credentials",
    "viewer": "viewer",
    "operator": "operator",
    "admin": "admin",
    "programming": "programming token (an operator's)",
    "gateway": "gateway token (its cell)",
    "other gateway": "gateway token (another cell)",
}
ALLOWED = "yes"

# rules a route applies inside, past its dependency (each names where the code says it)
RULES_INSIDE: dict[tuple[str, str], str] = {
    ("POST", "/api/v1/gateway/mount"): (
        "the mount interlock: 409 while the cell is not stopped for the mount, as for an "
        "operator's confirm-mount; only its own cell's recalibration (404 otherwise)"
    ),
    ("POST", "/api/v1/recalibrations/{recalibration_id}/approve"): (
        "overriding a FAILED verdict: admin only, with a written reason (403 otherwise; "
        "app/robots/gate.py)"
    ),
    ("POST", "/api/v1/parameter-versions/{version_id}/activate"): (
        "overriding a FAILED verdict or a rollback without a fresh check: admin only, with a "
        "written reason (403 otherwise; app/robots/gate.py)"
    ),
    ("PATCH", "/api/v1/robots/{robot_id}"): "needs a reason; audited with old and new values",
    ("POST", "/api/v1/robots/{robot_id}/compensate"): (
        "with store: true, the stored program is audited (as the programming token, if "
        "called with one)"
    ),
    ("POST", "/api/v1/programs/{program_id}/recompensate"): (
        "audited with the version it replaced"
    ),
    ("POST", "/api/v1/schedules"): "audited with its values (and the reason, if given)",
    ("PATCH", "/api/v1/schedules/{schedule_id}"): "needs a reason; audited with old and new",
    ("DELETE", "/api/v1/schedules/{schedule_id}"): "needs ?reason=; audited with its values",
    ("POST", "/api/v1/rods"): "replacing the current rod needs a reason; audited",
    ("DELETE", "/api/v1/rods/{rod_id}"): "needs ?reason=; audited with its values",
    ("POST", "/api/v1/fixtures"): "replacing the current fixture needs a reason; audited",
    ("DELETE", "/api/v1/fixtures/{fixture_id}"): "needs ?reason=; audited with its values",
}


@dataclass(frozen=True)
class Operation:
    method: str
    path: str
    need: str | None  # viewer | operator | admin | gateway | None (open)
    programming: bool = False  # a programming token is taken (with its user's role)


def _guards(route: APIRoute) -> set[Callable[..., Any]]:
    found = set()
    stack = list(route.dependant.dependencies)
    while stack:
        dep = stack.pop()
        if dep.call in NEEDS:
            found.add(dep.call)
        stack += dep.dependencies
    return found


def requirement(route: APIRoute) -> str | None:
    """The role (or gateway) a route's dependencies require; None when it declares none."""
    found = {NEEDS[call] for call in _guards(route)}
    if len(found) > 1:
        raise ValueError(f"{route.path} requires several callers: {sorted(found)}")
    return found.pop() if found else None


def takes_programming(route: APIRoute) -> bool:
    """Whether every guard of the route takes a programming token."""
    guards = _guards(route)
    return bool(guards) and guards <= TAKE_PROGRAMMING


def operations(app: FastAPI) -> list[Operation]:
    """Every API operation of ``app`` (not the mounted pages), by path then method. An
    operation that declares no caller must be one of ``OPEN_PATHS``."""
    from app.main import OPEN_PATHS

    out = []
    for ctx in iter_route_contexts(app.routes):
        if ctx.path is None or not ctx.methods:
            continue
        api = ctx.route if isinstance(ctx.route, APIRoute) else None
        need = requirement(api) if api else None
        if need is None and ctx.path not in OPEN_PATHS:
            raise ValueError(f"{ctx.path} declares no caller and is not an open path")
        programming = api is not None and takes_programming(api)
        out += [
            Operation(m, ctx.path, need, programming) for m in sorted(ctx.methods) if m != "HEAD"
        ]
    return sorted(out, key=lambda o: (o.path, o.method))


def expected(op: Operation, caller: str) -> str:
    """``yes`` (allowed), or the refusal's status: 401, 403, or 404 (another cell's job)."""
    if op.need is None:
        return ALLOWED
    if caller == "anonymous":
        return "401"
    if op.need == "gateway":
        if caller == "gateway":
            return ALLOWED
        if caller == "other gateway":
            return "404" if "{job_id}" in op.path else ALLOWED
        return "403"
    if caller in ("gateway", "other gateway"):
        return "403"
    if caller == "programming":  # an operator's token, on the routes that take one
        return ALLOWED if op.programming and ROLE_RANK["operator"] >= ROLE_RANK[op.need] else "403"
    return ALLOWED if ROLE_RANK[caller] >= ROLE_RANK[op.need] else "403"


def _row(cells: Iterable[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def render(ops: list[Operation]) -> str:
    head = [
        "# Authorization matrix",
        "",
        "Generated from the code by `python -m app.authmatrix` (`make authorization`);",
        "do not edit by hand: `tests/app/test_authorization.py` fails when this file and the",
        "code disagree, and sends a real request for every cell of the table with that",
        "caller's credentials.",
        "",
        "Callers: a user's credentials (a login session or an API token: both carry the",
        "user's role, viewer < operator < admin, each role allowed what the ones below it",
        "are), a cell's gateway token, or none. A gateway token reaches only",
        "`/api/v1/gateway/` and, there, only its own cell's jobs (another cell's job is 404:",
        "it does not exist for that token); user credentials reach no gateway route. A",
        "login session's unsafe requests also need its CSRF token (`X-CSRF-Token`).",
        "An API token of the programming scope (`POST /api/v1/tokens` with",
        '`"scope": "programming"`, an operator\'s or an admin\'s: for an offline-programming',
        "system, docs/compensation.md) reaches only compensation, the programs routes and",
        "the reads of robots and their parameter versions, with its user's role; elsewhere",
        "it is refused with 403 naming its scope. Its compensations and programs are",
        "audited as the token (`details.api_token`). The column shows an operator's one.",
        "`yes`: allowed (the request is then judged on its content); a number: refused with",
        "that status (problem+json naming the field). The last column states the rules a",
        "route applies inside, past its credentials.",
        "",
        "Plant policy (warning and alarm levels, check schedules, fixtures, rods) is the",
        "admin's; creating a cell or a robot (with its first levels) is an operator's. An",
        "approval is an operator's; overriding a failed verdict is only an admin's.",
        "",
    ]
    titles = ["Method", "Path", *(CALLER_TITLES[c] for c in CALLERS), "Inside the route"]
    lines = [_row(titles), _row(["---"] * len(titles))]
    for op in ops:
        cells = [expected(op, c) for c in CALLERS]
        rule = RULES_INSIDE.get((op.method, op.path), "")
        lines.append(_row([op.method, f"`{op.path}`", *cells, rule]))
    counts = {c: sum(expected(o, c) == ALLOWED for o in ops) for c in CALLERS}
    foot = [
        "",
        f"{len(ops)} operations; allowed: "
        + ", ".join(f"{CALLER_TITLES[c]} {counts[c]}" for c in CALLERS)
        + ".",
        "",
        "The dashboard's pages (`/`, `/robots/{id}`, `/jobs/{id}`, ...) are not API",
        "operations: they need a login session (else a redirect to `/login`), show an",
        "operator's controls only to operators and admins, and `/admin/*` only to admins;",
        "every action on them is a call to the operations above (docs/dashboard.md).",
    ]
    return "\n".join(head + lines + foot) + "\n"


def app_for_listing() -> FastAPI:
    """The service's app, made only to read its routes (nothing is connected or started)."""
    from app.main import create_app
    from app.settings import Settings

    folder = Path(tempfile.mkdtemp(prefix="multical-authmatrix-"))
    settings = Settings(
        environment="development",
        database_url=f"sqlite:///{folder / 'unused.sqlite3'}",
        data_dir=folder,
        worker="external",
    )
    return create_app(settings)


def main() -> int:
    sys.stdout.write(render(operations(app_for_listing())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
