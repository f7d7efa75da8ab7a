"""The gateway's dispatcher (``app.gateway.endpoints.GatewayRoutes``) against FastAPI's own
handling of the same routes: the same app with and without the dispatcher, on one database,
answer each request alike (status, headers, problem+json bodies), good input and bad; the
dispatcher answers the good requests and what their units refuse, and leaves the rest to
the FastAPI routes. The OpenAPI document still describes the routes."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest
from apphelp import make_job, readings_for
from appworld import World, test_settings
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import Connection, Engine
from sqlalchemy.orm import sessionmaker

from app.db import Database
from app.gateway.endpoints import _HEARTBEAT, _READINGS, GatewayRoutes, _parse, _validate
from app.main import create_app

G = "/api/v1/gateway"
MOST = 5  # readings per post, so that a batch over the limit stays small


def _app(database_url: str, connection: Connection, engine: Engine, *, dispatcher: bool) -> FastAPI:
    database = Database(engine)
    bound = sessionmaker(
        bind=connection, join_transaction_mode="create_savepoint", expire_on_commit=False
    )
    database.read_sessions = database.write_sessions = bound
    app = create_app(test_settings(database_url, max_readings_per_post=MOST), database)
    if not dispatcher:  # FastAPI's request handling alone, as before the dispatcher
        app.user_middleware = [m for m in app.user_middleware if m.cls is not GatewayRoutes]
    return app


def _dispatcher(app: FastAPI) -> GatewayRoutes | None:
    layer: Any = app.middleware_stack
    while layer is not None:
        if isinstance(layer, GatewayRoutes):
            return layer
        layer = getattr(layer, "app", None)
    return None


@dataclass
class Pair:
    fast: TestClient
    plain: TestClient

    @property
    def answered(self) -> int:
        dispatcher = _dispatcher(self.fast.app)  # type: ignore[arg-type]
        assert dispatcher is not None and _dispatcher(self.plain.app) is None  # type: ignore[arg-type]
        return dispatcher.answered


@pytest.fixture
def pair(database_url: str, connection: Connection, engine: Engine) -> Iterator[Pair]:
    fast = _app(database_url, connection, engine, dispatcher=True)
    plain = _app(database_url, connection, engine, dispatcher=False)
    with (
        TestClient(fast, raise_server_exceptions=False) as f,
        TestClient(plain, raise_server_exceptions=False) as p,
    ):
        yield Pair(f, p)


def _same(fast: Any, plain: Any, what: str) -> None:
    """One answer as the other: status, every header in order, the body (the clock's
    ``server_time`` and so the length aside)."""
    assert fast.status_code == plain.status_code, (what, fast.text, plain.text)
    timed = b"server_time" in plain.content
    heads = [(k, v) for k, v in fast.headers.raw if not (timed and k == b"content-length")]
    assert heads == [
        (k, v) for k, v in plain.headers.raw if not (timed and k == b"content-length")
    ], what
    if plain.content and plain.headers.get("content-type", "").endswith("json"):
        a, b = fast.json(), plain.json()
        if isinstance(a, dict) and timed:
            a.pop("server_time"), b.pop("server_time")
        assert a == b, what
    else:
        assert fast.content == plain.content, what


def _both(pair: Pair, method: str, path: str, **kw: Any) -> tuple[Any, Any, bool]:
    before = pair.answered
    fast = pair.fast.request(method, path, **kw)
    answered = pair.answered > before
    plain = pair.plain.request(method, path, **kw)
    _same(fast, plain, f"{method} {path} {kw}")
    return fast, plain, answered


def _warm(pair: Pair, world: World) -> None:
    """The tokens in the fast app's cache (a token's first request is FastAPI's), and each
    route's first request answered by FastAPI (the dispatcher learns the router's scope)."""
    for cell in ("A", "B"):
        r = pair.fast.get(f"{G}/status", headers=world.auth(cell))
        assert r.status_code == 200, r.text
    a, nothing = world.auth("A"), f"{G}/jobs/2147483647"
    cases: list[tuple[str, str, dict[str, Any]]] = [
        ("GET", f"{G}/status", {}),
        ("POST", f"{G}/heartbeat", {"json": {"state": "idle"}}),
        ("GET", f"{G}/next-job", {}),
        ("POST", f"{nothing}/complete", {}),
        ("POST", f"{nothing}/fail", {"json": {"reason": "x"}}),
        ("POST", f"{nothing}/readings", {"json": [{}], "headers": {"Idempotency-Key": "k"}}),
    ]
    for method, path, kw in cases:
        kw["headers"] = a | kw.get("headers", {})
        r = pair.fast.request(method, path, **kw)
        assert r.status_code in (200, 204, 404, 422), r.text


def test_good_requests_are_answered_by_the_dispatcher_as_by_fastapi(
    pair: Pair, world: World
) -> None:
    _warm(pair, world)
    a = world.auth("A")
    for method, path, kw in [
        ("GET", f"{G}/status", {}),
        ("POST", f"{G}/heartbeat", {"json": {"state": "busy", "detail": "welding"}}),
        ("POST", f"{G}/heartbeat", {"json": {"state": "idle"}}),
        ("GET", f"{G}/next-job", {}),  # 204
    ]:
        assert _both(pair, method, path, headers=a, **kw)[2], path
    job = make_job(pair.plain, world, n=3)
    fast, _, answered = _both(pair, "GET", f"{G}/next-job", headers=a)  # handed out, again
    assert answered and fast.json()["job_id"] == job["id"]
    offer = fast.json()
    url = f"{G}/jobs/{offer['job_id']}"
    first = pair.fast.post(
        f"{url}/readings", json=readings_for(offer), headers=a | {"Idempotency-Key": "k1"}
    )
    assert first.status_code == 201 and first.json()["stored"] == 3, first.text
    fast, _, answered = _both(
        pair,
        "POST",
        f"{url}/readings",
        json=readings_for(offer),
        headers=a | {"Idempotency-Key": "k1"},
    )
    assert answered and fast.status_code == 200 and fast.json()["replayed"]
    fast, _, answered = _both(pair, "POST", f"{url}/complete", headers=a)  # complete, repeated
    assert answered and fast.json()["state"] == "completed"
    metrics = pair.fast.get("/metrics").text
    assert f'route="{G}/jobs/{{job_id}}/complete",status="200"' in metrics
    assert f'method="GET",route="{G}/status",status="200"' in metrics
    job = make_job(pair.plain, world, n=2)
    pair.plain.get(f"{G}/next-job", headers=a)
    before = pair.answered
    r = pair.fast.post(f"{G}/jobs/{job['id']}/fail", json={"reason": "probe crashed"}, headers=a)
    assert r.status_code == 200 and r.json()["state"] == "failed" and pair.answered == before + 1
    _both(pair, "POST", f"{G}/jobs/{job['id']}/fail", json={"reason": "again"}, headers=a)  # 409


def _bad_inputs(world: World, job: int, others: int) -> list[tuple[str, str, dict[str, Any]]]:
    """(method, path, request keywords): refused, by the FastAPI route or by the unit."""
    a, op = world.auth("A"), world.auth("operator")
    key = {"Idempotency-Key": "bad-1"}
    good = [
        {
            "target_id": 2147483647,
            "joints_deg": [0.0] * 6,
            "displacement_mm": [0.0, 0.0, 0.0],
            "measured_at": "2026-12-12T05:00:00Z",
        }
    ]
    js = {"Content-Type": "application/json"}
    cases: list[tuple[str, str, dict[str, Any]]] = [
        # credentials
        ("GET", f"{G}/status", {}),
        ("GET", f"{G}/status", {"headers": {"Authorization": "Bearer mcg_not-a-real-token"}}),
        ("GET", f"{G}/status", {"headers": {"Authorization": "Basic dXNlcjpwdw=="}}),
        ("GET", f"{G}/status", {"headers": {"Authorization": "Bearer "}}),
        ("GET", f"{G}/next-job", {"headers": op}),
        ("POST", f"{G}/heartbeat", {"headers": op, "json": {"state": "idle"}}),
        ("POST", f"{G}/heartbeat", {"json": {"state": "idle"}}),  # no credentials, a body
        ("POST", f"{G}/jobs/{job}/complete", {"headers": {"Authorization": "Bearer mcg_x"}}),
        # methods and paths
        ("POST", f"{G}/status", {"headers": a}),
        ("HEAD", f"{G}/status", {"headers": a}),
        ("GET", f"{G}/heartbeat", {"headers": a}),
        ("DELETE", f"{G}/next-job", {"headers": a}),
        ("PUT", f"{G}/jobs/{job}/complete", {"headers": a}),
        ("GET", f"{G}/jobs/{job}/readings", {"headers": a}),
        ("GET", f"{G}/status/", {"headers": a, "follow_redirects": False}),
        ("GET", f"{G}/", {"headers": a}),
        ("GET", f"{G}/nothing", {"headers": a}),
        ("POST", f"{G}/jobs/0/complete", {"headers": a}),
        ("POST", f"{G}/jobs/abc/complete", {"headers": a}),
        ("POST", f"{G}/jobs/01/complete", {"headers": a}),
        ("POST", f"{G}/jobs/+1/complete", {"headers": a}),
        ("POST", f"{G}/jobs/2147483648/complete", {"headers": a}),
        ("POST", f"{G}/jobs/99999999999/complete", {"headers": a}),
        ("POST", f"{G}/jobs/{job}/complete/more", {"headers": a}),
        ("POST", f"{G}/jobs//complete", {"headers": a}),
        ("POST", f"{G}/jobs/{job}/start", {"headers": a}),
        # the units' refusals (the dispatcher answers these)
        ("POST", f"{G}/jobs/{others}/complete", {"headers": a}),  # another cell's job: 404
        ("POST", f"{G}/jobs/2147483647/complete", {"headers": a}),
        ("POST", f"{G}/jobs/{job}/complete", {"headers": a}),  # not every reading: 409
        ("POST", f"{G}/jobs/{others}/fail", {"headers": a, "json": {"reason": "x"}}),
        ("POST", f"{G}/jobs/{others}/readings", {"headers": a | key, "json": good}),
        ("POST", f"{G}/jobs/{job}/readings", {"headers": a | key, "json": good}),  # not its target
        # heartbeat bodies
        ("POST", f"{G}/heartbeat", {"headers": a}),
        ("POST", f"{G}/heartbeat", {"headers": a, "json": {}}),
        ("POST", f"{G}/heartbeat", {"headers": a, "json": {"state": "asleep"}}),
        ("POST", f"{G}/heartbeat", {"headers": a, "json": {"state": "idle", "x": 1}}),
        ("POST", f"{G}/heartbeat", {"headers": a, "json": {"state": "idle", "detail": "d" * 1001}}),
        ("POST", f"{G}/heartbeat", {"headers": a, "json": ["idle"]}),
        ("POST", f"{G}/heartbeat", {"headers": a, "content": b"{state: idle}"}),
        ("POST", f"{G}/heartbeat", {"headers": a, "content": b'{"state":"idle","detail":"\xff"}'}),
        ("POST", f"{G}/heartbeat", {"headers": a, "content": b'\xef\xbb\xbf{"state":"idle"}'}),
        ("POST", f"{G}/heartbeat", {"headers": a, "content": b'{"state":"idle","detail":NaN}'}),
        ("POST", f"{G}/heartbeat", {"headers": a, "content": b"[" * 50_000}),  # deep
        ("POST", f"{G}/heartbeat", {"headers": a, "content": b'{"a":' * 3000 + b"1" + b"}" * 3000}),
        (
            "POST",
            f"{G}/heartbeat",
            {"headers": a | {"Content-Length": "99999999"}, "content": b"{}"},
        ),
        (
            "POST",
            f"{G}/heartbeat",
            {"headers": a, "json": {"state": "idle", "detail": "d" * 70_000}},
        ),
        ("POST", f"{G}/jobs/{others}/fail", {"headers": a, "json": {"reason": "r" * 70_000}}),
        # readings: the key, the body
        ("POST", f"{G}/jobs/{job}/readings", {"headers": a, "json": good}),
        (
            "POST",
            f"{G}/jobs/{job}/readings",
            {"headers": a | {"Idempotency-Key": ""}, "json": good},
        ),
        (
            "POST",
            f"{G}/jobs/{job}/readings",
            {"headers": a | {"Idempotency-Key": "k" * 201}, "json": good},
        ),
        (
            "POST",
            f"{G}/jobs/{job}/readings",
            {"headers": a | {"Idempotency-Key": "k\x7f"}, "json": good},
        ),
        (
            "POST",
            f"{G}/jobs/{job}/readings",
            {"headers": a | {"Idempotency-Key": b"caf\xe9"}, "json": good},
        ),
        ("POST", f"{G}/jobs/{job}/readings", {"headers": a | key, "json": []}),
        ("POST", f"{G}/jobs/{job}/readings", {"headers": a | key, "json": {}}),
        ("POST", f"{G}/jobs/{job}/readings", {"headers": a | key, "json": good * (MOST + 1)}),
        ("POST", f"{G}/jobs/{job}/readings", {"headers": a | key, "content": b"[" * 50_000}),
        ("POST", f"{G}/jobs/{job}/readings", {"headers": a | key, "content": b"\xff\xfe[]"}),
        ("POST", f"{G}/jobs/{job}/readings", {"headers": a | key, "json": [good[0] | {"x": 1}]}),
        (
            "POST",
            f"{G}/jobs/{job}/readings",
            {"headers": a | key, "json": [good[0] | {"target_id": 1.0}]},
        ),
        (
            "POST",
            f"{G}/jobs/{job}/readings",
            {"headers": a | key, "json": [good[0] | {"joints_deg": [1e9]}]},
        ),
        (
            "POST",
            f"{G}/jobs/{job}/readings",
            {"headers": a | key, "json": [good[0] | {"measured_at": "2026-12-12T05:00:00"}]},
        ),
        (
            "POST",
            f"{G}/jobs/{job}/readings",
            {"headers": a | key, "json": [good[0] | {"displacement_mm": [0, 0]}]},
        ),
        ("POST", f"{G}/jobs/{job}/readings", {"headers": a | key, "content": b"x" * 6000}),  # 413
        ("POST", f"{G}/jobs/abc/readings", {"headers": a, "json": []}),
        # fail: the content type and the body
        ("POST", f"{G}/jobs/{job}/fail", {"headers": a, "content": b'{"reason":"x"}'}),
        (
            "POST",
            f"{G}/jobs/{job}/fail",
            {"headers": a | {"Content-Type": "text/plain"}, "content": b'{"reason":"x"}'},
        ),
        (
            "POST",
            f"{G}/jobs/{others}/fail",
            {
                "headers": a | {"Content-Type": "application/json; charset=utf-8"},
                "content": b'{"reason":"x"}',
            },
        ),
        (
            "POST",
            f"{G}/jobs/{others}/fail",
            {
                "headers": a | {"Content-Type": "application/merge-patch+json"},
                "content": b'{"reason":"x"}',
            },
        ),
        (
            "POST",
            f"{G}/jobs/{others}/fail",
            {"headers": a | js, "content": b'\xef\xbb\xbf{"reason":"x"}'},
        ),
        ("POST", f"{G}/jobs/{job}/fail", {"headers": a | js, "content": b""}),
        ("POST", f"{G}/jobs/{job}/fail", {"headers": a | js, "content": b"{"}),
        ("POST", f"{G}/jobs/{job}/fail", {"headers": a | js, "content": b"[" * 50_000}),
        ("POST", f"{G}/jobs/{job}/fail", {"headers": a | js, "content": b'{"reason":"\xff"}'}),
        ("POST", f"{G}/jobs/{job}/fail", {"headers": a, "json": {"reason": ""}}),
        ("POST", f"{G}/jobs/{job}/fail", {"headers": a, "json": {"reason": "r" * 1001}}),
        ("POST", f"{G}/jobs/{job}/fail", {"headers": a, "json": {"why": "x"}}),
        ("POST", f"{G}/jobs/0/fail", {"headers": a, "json": {"why": "x"}}),
        (
            "POST",
            f"{G}/jobs/0/fail",
            {"headers": {"Authorization": "Bearer mcg_x"}, "content": b"{"},
        ),
    ]
    return cases


def test_bad_input_is_refused_as_fastapi_refuses_it(pair: Pair, world: World) -> None:
    _warm(pair, world)
    job = make_job(pair.plain, world, n=2)["id"]
    others = make_job(pair.plain, world, cell="B")["id"]
    assert pair.plain.get(f"{G}/next-job", headers=world.auth("A")).json()["job_id"] == job
    answered = set()
    for i, (method, path, kw) in enumerate(_bad_inputs(world, job, others)):
        fast, _, by_dispatcher = _both(pair, method, path, **kw)
        assert fast.status_code >= 400 or fast.status_code == 307, (method, path, fast.text)
        if by_dispatcher:
            answered.add(i)
    cases = _bad_inputs(world, job, others)
    # the dispatcher answered exactly the refusals of the units (the rest went to FastAPI)
    assert sorted(cases[i][1].rsplit("/", 1)[-1] for i in answered) == sorted(
        ["complete", "complete", "complete", "fail", "fail", "readings", "readings"]
    ), [cases[i] for i in answered]
    assert pair.plain.get(f"{G}/next-job", headers=world.auth("A")).json()["job_id"] == job


def test_a_token_not_in_the_cache_is_looked_up_by_the_route_then_dispatched(
    pair: Pair, world: World
) -> None:
    a = world.auth("A")
    before = pair.answered
    assert pair.fast.get(f"{G}/status", headers=a).status_code == 200
    assert pair.answered == before  # the route looked the token up (and cached it)
    assert pair.fast.get(f"{G}/status", headers=a).status_code == 200
    assert pair.answered == before + 1


@pytest.mark.parametrize(
    "raw",
    [
        b'{"state":"idle"}',
        b' {"state":"busy","detail":"a\\u0000\\u00e9"} \n',
        b'{"state":"idle","state":"fault"}',
        b'\xef\xbb\xbf{"state":"idle"}',
        b'{"state":"idle","detail":"\\ud800"}',
        b'{"state":"idle","detail":"\xed\xa0\x80"}',
        b'{"state":"idle","detail":NaN}',
        b'{"state":"idle"}\x0c',
    ],
)
def test_a_heartbeat_the_dispatcher_takes_is_one_the_route_takes_alike(raw: bytes) -> None:
    """JSON-mode validation (the dispatcher's) against the route's parse and Python-mode
    validation: whatever the first takes, the second takes as the same value."""
    try:
        fast = _HEARTBEAT.validate_json(raw)
    except ValueError:
        return
    assert _validate(_parse(raw), _HEARTBEAT) == fast


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("", ""),
        ('"target_id": 1', '"target_id": 1.0'),
        ('"target_id": 1', '"target_id": "1"'),
        ('"target_id": 1', '"target_id": 1, "target_id": 2'),
        ("[1, 2.5, 100.0]", "[1, 2.5, 1E2, -0]"),
        ("[1, 2.5, 100.0]", "[3600.0000000000001]"),
        ("[0, -0.0, 0.001]", "[0, 0, 1e400]"),
        ("[0, -0.0, 0.001]", "[0, 0, 1" + "0" * 400 + "]"),
        ("2026-12-12T05:00:00Z", "2026-12-12t05:00:00z"),
        ("2026-12-12T05:00:00Z", "2026-12-12 05:00:00+02:00"),
        ("2026-12-12T05:00:00Z", "2026-12-12T05:00:00.123456789Z"),
        ("2026-12-12T05:00:00Z", "2026-12-12T05:00Z"),
        ("2026-12-12T05:00:00Z", "2026-12-12T05:00:00"),
        ("2026-12-12T05:00:00Z", "2026-12-12T05:00:00+0200"),
        ("2026-12-12T05:00:00Z", "2026-12-12T05:00:00Z "),
        ('"2026-12-12T05:00:00Z"', "1700000000"),
    ],
)
def test_a_batch_the_dispatcher_takes_is_one_the_route_takes_alike(old: str, new: str) -> None:
    raw = (
        '[{"target_id": 1, "joints_deg": [1, 2.5, 100.0], "displacement_mm": [0, -0.0, 0.001],'
        ' "measured_at": "2026-12-12T05:00:00Z"}]'
    ).replace(old, new)
    try:
        fast = _READINGS.validate_json(raw.encode())
    except ValueError:
        return
    assert _validate(_parse(raw.encode())) == fast


def test_the_openapi_document_describes_the_gateway_routes(pair: Pair) -> None:
    doc = pair.fast.get("/openapi.json").json()
    assert doc == pair.plain.get("/openapi.json").json()
    paths, schemas = doc["paths"], doc["components"]["schemas"]

    def ok(path: str, method: str, code: str = "200") -> str:
        ref: str = paths[path][method]["responses"][code]["content"]["application/json"]["schema"][
            "$ref"
        ]
        return ref.rsplit("/", 1)[-1].rsplit("__", 1)[-1]  # JobState: the module's name too

    assert ok(f"{G}/status", "get") == "CellStatus"
    assert ok(f"{G}/heartbeat", "post") == "CellStatus"
    assert ok(f"{G}/next-job", "get") == "JobOffer"
    assert "204" in paths[f"{G}/next-job"]["get"]["responses"]
    assert ok(f"{G}/jobs/{{job_id}}/readings", "post", "201") == "IngestOut"
    assert ok(f"{G}/jobs/{{job_id}}/complete", "post") == "JobState"
    assert ok(f"{G}/jobs/{{job_id}}/fail", "post") == "JobState"
    body = paths[f"{G}/jobs/{{job_id}}/readings"]["post"]["requestBody"]["content"]
    assert body["application/json"]["schema"]["type"] == "array"
    assert set(body["application/json"]["schema"]["items"]["properties"]) >= {
        "target_id",
        "joints_deg",
        "displacement_mm",
        "measured_at",
    }
    heartbeat = paths[f"{G}/heartbeat"]["post"]["requestBody"]["content"]["application/json"]
    assert heartbeat["schema"]["properties"]["state"]["enum"] == ["idle", "busy", "fault"]
    fail = paths[f"{G}/jobs/{{job_id}}/fail"]["post"]["requestBody"]["content"]
    assert fail["application/json"]["schema"]["$ref"].endswith("FailIn")
    assert "FailIn" in schemas and "CellStatus" in schemas
    params = {p["name"] for p in paths[f"{G}/jobs/{{job_id}}/readings"]["post"]["parameters"]}
    assert params == {"job_id", "Idempotency-Key"}
