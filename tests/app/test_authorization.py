"""Every route of the app, enumerated from ``app.routes``: refused without credentials, with
the wrong role, and (gateway job routes) with another cell's gateway token. Only login,
health, metrics and the docs are open. A new route without an auth dependency fails here."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from apphelp import make_job
from appworld import World
from fastapi.routing import APIRoute, iter_route_contexts
from fastapi.testclient import TestClient

from app.auth import service as auth
from app.deps import current_admin, current_operator, current_viewer, gateway_cell
from app.main import OPEN_PATHS

NEEDS: dict[Callable[..., Any], str] = {
    current_viewer: "viewer",
    current_operator: "operator",
    current_admin: "admin",
    gateway_cell: "gateway",
}
WRONG = {
    "viewer": ["A"],
    "operator": ["viewer", "A"],
    "admin": ["viewer", "operator", "A"],
    "gateway": ["viewer", "operator", "admin"],
}
RIGHT = {"viewer": "viewer", "operator": "operator", "admin": "admin", "gateway": "A"}


def _requirement(route: APIRoute) -> str | None:
    found: set[str] = set()
    stack = list(route.dependant.dependencies)
    while stack:
        dep = stack.pop()
        if dep.call in NEEDS:
            found.add(NEEDS[dep.call])
        stack += dep.dependencies
    assert len(found) <= 1, (route.path, found)
    return found.pop() if found else None


def _routes(app: Any) -> list[tuple[str, str, Any]]:
    out = []
    for ctx in iter_route_contexts(app.routes):
        for method in sorted(ctx.methods or ()):
            if method != "HEAD":
                assert ctx.path is not None, ctx.route  # a route with methods has a path
                out.append((method, ctx.path, ctx.route))
    return out


def _ids(client: TestClient, world: World, db: Any) -> dict[str, int]:
    job = make_job(client, world, "A")
    client.get("/api/v1/gateway/next-job", headers=world.auth("A"))
    op = world.auth("operator")
    rid = world.robots["A"].id
    sched = client.post(
        "/api/v1/schedules", json={"robot_id": rid, "interval_s": 60}, headers=world.auth("admin")
    )
    rods = client.get("/api/v1/rods", headers=op).json()["items"]
    fixtures = client.get("/api/v1/fixtures", headers=op).json()["items"]
    spare_api, _ = auth.create_api_token(db, world.users["viewer"], "spare", None, None)
    spare_gw, _ = auth.create_gateway_token(db, world.cells["A"], "spare", None)
    db.commit()
    return {
        "cell_id": world.cells["A"].id,
        "robot_id": rid,
        "job_id": job["id"],
        "session_id": job["session_id"],
        "schedule_id": sched.json()["id"],
        "rod_id": rods[0]["id"],
        "fixture_id": fixtures[0]["id"],
        "user_id": world.users["viewer"].id,
        "token_id": spare_api.id,
        "version_id": 1,
        "gateway_token_id": spare_gw.id,
        # monitoring routes: ids that need not exist (a guard answers before the lookup)
        "check_id": 1,
        "alarm_id": 1,
        "recalibration_id": 1,
        "model_id": 1,  # the TX90's stored robot model (the world's robots made it)
    }


ONE_READING = {
    "target_id": 1,
    "joints_deg": [0.0] * 6,
    "displacement_mm": [0.0] * 3,
    "measured_at": "2026-12-12T05:00:00Z",
}
VALID_GATEWAY_BODIES = {"readings": [ONE_READING], "fail": {"reason": "test"}, "complete": None}


def _call(
    client: TestClient,
    method: str,
    path: str,
    ids: dict[str, int],
    headers: Any,
    body: Any = ...,
) -> Any:
    url = path
    for name, value in ids.items():
        if path.startswith("/api/v1/gateway-tokens") and name == "token_id":
            value = ids["gateway_token_id"]
        url = url.replace("{" + name + "}", str(value))
    assert "{" not in url, f"no id for a parameter of {path}"
    if body is ...:
        body = {} if method in ("POST", "PATCH", "PUT") else None
    r = client.request(method, url, json=body, headers=headers)
    if 400 <= r.status_code < 500:  # every 4xx of every route: problem+json naming the field
        assert r.headers["content-type"] == "application/problem+json", (method, path, r.text)
        assert r.json()["field"] and r.json()["status"] == r.status_code, (method, path, r.text)
    return r


def test_every_route_is_guarded(client: TestClient, world: World, db: Any) -> None:
    routes = _routes(client.app)
    assert len(routes) > 50
    ids = _ids(client, world, db)
    checked: list[str] = []
    for method, path, route in routes:
        if path in OPEN_PATHS:
            r = _call(client, method, path, ids, {})
            assert r.status_code not in (401, 403), (method, path, r.status_code)
            continue
        assert isinstance(route, APIRoute), path
        need = _requirement(route)
        assert need is not None, f"{method} {path} has no authentication dependency"
        r = _call(client, method, path, ids, {})
        assert r.status_code == 401, (method, path, "no credentials", r.status_code)
        assert r.headers["content-type"].startswith("application/problem+json")
        for who in WRONG[need]:
            r = _call(client, method, path, ids, world.auth(who))
            assert r.status_code == 403, (method, path, who, r.status_code, r.text)
        if need == "gateway" and "{job_id}" in path:
            # another cell's token, with a valid request: refused as not its job
            body = VALID_GATEWAY_BODIES[path.rsplit("/", 1)[1]]
            headers = world.auth("B") | {"Idempotency-Key": "k"}
            r = _call(client, method, path, ids, headers, body)
            assert r.status_code == 404, (method, path, "cell B", r.status_code)
        checked.append(f"{method} {path}")
    # and the right credentials are not refused (the refusals above are not vacuous);
    # deletions last, as they take the ids away
    for method, path, route in sorted(routes, key=lambda r: r[0] == "DELETE"):
        if path in OPEN_PATHS:
            continue
        need = _requirement(route)
        r = _call(client, method, path, ids, world.auth(RIGHT[need or "viewer"]))
        assert r.status_code not in (401, 403), (method, path, r.status_code, r.text)
    assert len(checked) == len(routes) - len([r for r in routes if r[1] in OPEN_PATHS])


def test_open_routes_are_exactly_login_health_metrics_docs(client: TestClient) -> None:
    open_found = {path for _, path, _ in _routes(client.app) if path in OPEN_PATHS}
    assert open_found == set(OPEN_PATHS)


def test_cookie_writes_need_the_csrf_token_on_every_unsafe_route(
    client: TestClient, world: World, db: Any
) -> None:
    ids = _ids(client, world, db)
    r = client.post("/api/v1/auth/login", json={"username": "admin", "password": "password-admin"})
    assert r.status_code == 200
    for method, path, route in _routes(client.app):
        if path in OPEN_PATHS or method == "GET" or _requirement(route) == "gateway":
            continue
        r = _call(client, method, path, ids, {})
        assert r.status_code == 403, (method, path, r.status_code)
        assert r.json()["field"] == "header.X-CSRF-Token"


def test_other_cells_token_sees_only_its_own_cell(client: TestClient, world: World) -> None:
    make_job(client, world, "A")
    gw_b = world.auth("B")
    assert client.get("/api/v1/gateway/next-job", headers=gw_b).status_code == 204
    assert (
        client.get("/api/v1/gateway/status", headers=gw_b).json()["cell_id"] == world.cells["B"].id
    )
    client.post("/api/v1/gateway/heartbeat", json={"state": "busy"}, headers=gw_b)
    a = client.get(f"/api/v1/cells/{world.cells['A'].id}", headers=world.auth("viewer")).json()
    assert a["robot_state"] == "unknown"


def test_every_route_refuses_wrong_credentials(client: TestClient, world: World, db: Any) -> None:
    """Present but wrong credentials are 401 on every guarded route, whatever role it needs:
    unknown tokens of each kind, a revoked and an expired API token, a deactivated user's
    token, a revoked gateway token, a session cookie that was never issued."""
    import datetime as dt

    from app.models import utcnow

    ids = _ids(client, world, db)
    revoked, revoked_secret = auth.create_api_token(db, world.users["admin"], "r", None, None)
    expired, expired_secret = auth.create_api_token(db, world.users["admin"], "e", None, None)
    gone_gw, gone_gw_secret = auth.create_gateway_token(db, world.cells["A"], "r", None)
    idle = auth.create_user(db, "idle", "password-idle", "admin", None)
    _, idle_secret = auth.create_api_token(db, idle, "i", None, None)
    revoked.revoked_at = gone_gw.revoked_at = utcnow()
    expired.expires_at = utcnow() - dt.timedelta(seconds=1)
    idle.is_active = False
    db.commit()
    wrong = [
        {"Authorization": f"Bearer {t}"}
        for t in ("mco_unknown", "mcg_unknown", "nonsense", revoked_secret, expired_secret)
    ]
    wrong += [{"Authorization": f"Bearer {idle_secret}"}, {"Authorization": "Basic YTpi"}]
    wrong += [{"Authorization": f"Bearer {gone_gw_secret}"}]
    wrong += [{"Cookie": "multical_session=mcs_never-issued"}]
    n = 0
    for method, path, _route in _routes(client.app):
        if path in OPEN_PATHS:
            continue
        for headers in wrong:
            r = _call(client, method, path, ids, headers)
            assert r.status_code == 401, (method, path, headers, r.status_code, r.text)
            n += 1
    assert n > 50 * len(wrong)
