"""Bad input on the three routes that store measurements and results: the gateway readings,
the session upload and the parameter-version route. NaN and Infinity (sent as raw bytes: JSON
has neither, Python's json writes them), huge arrays, wrong lengths, displacements outside the
sensors' range, unknown targets and positions, malformed JSON, bodies over
MULTICAL_MAX_BODY_BYTES. Each is a 4xx problem+json naming the field, and nothing is stored
(rows counted before and after)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Connection, Engine, func, select
from sqlalchemy.orm import Session, sessionmaker

import multical
from app.db import Database
from app.main import create_app
from app.models import IngestBatch, MeasurementSession, ParameterVersion, Reading
from multical.simulate import simulate_session
from tests.support.api import assert_problem, make_job, readings_for
from tests.support.world import World, test_settings

LIMIT = 256 * 1024  # MULTICAL_MAX_BODY_BYTES for these tests
TABLES = (Reading, IngestBatch, MeasurementSession, ParameterVersion)


@pytest.fixture
def small(database_url: str, connection: Connection, engine: Engine) -> Iterator[TestClient]:
    """The conftest client, with a small body limit."""
    database = Database(engine)
    bound = sessionmaker(
        bind=connection, join_transaction_mode="create_savepoint", expire_on_commit=False
    )
    database.read_sessions = database.write_sessions = bound
    app = create_app(test_settings(database_url, max_body_bytes=LIMIT), database)
    with TestClient(app) as c:
        yield c


@pytest.fixture(scope="module")
def simulated() -> tuple[dict[str, Any], dict[str, Any]]:
    session, _ = simulate_session(per_position=4, seed=5)
    return session.to_dict(), multical.calibrate(session).to_dict()


def _counts(db: Session) -> tuple[int, ...]:
    db.expire_all()
    return tuple(int(db.scalar(select(func.count()).select_from(t)) or 0) for t in TABLES)


def _raw(client: TestClient, url: str, body: bytes | str, headers: dict[str, str]) -> Any:
    content = body.encode() if isinstance(body, str) else body
    return client.post(url, content=content, headers=headers | {"Content-Type": "application/json"})


def _with(doc: Any, path: str, raw: str) -> str:
    """``doc`` as JSON with the value at ``path`` (a dotted path, ints index lists) replaced
    by the raw JSON text ``raw`` (e.g. ``NaN``)."""
    marker = "__RAW_VALUE__"
    node = doc = json.loads(json.dumps(doc))
    *parents, last = [int(p) if p.isdigit() else p for p in path.split(".")]
    for p in parents:
        node = node[p]
    node[last] = marker
    return json.dumps(doc).replace(f'"{marker}"', raw)


NON_FINITE = ["NaN", "Infinity", "-Infinity", "1e999"]


def test_gateway_readings_refuse_bad_input(small: TestClient, world: World, db: Session) -> None:
    make_job(small, world, n=3)
    offer = small.get("/api/v1/gateway/next-job", headers=world.auth("A")).json()
    url = f"/api/v1/gateway/jobs/{offer['job_id']}/readings"
    good = readings_for(offer)
    gw = world.auth("A") | {"Idempotency-Key": "bad-input"}

    def refused(body: bytes | str | Any, status: int, field: str) -> None:
        raw = body if isinstance(body, bytes | str) else json.dumps(body)
        assert_problem(_raw(small, url, raw, gw), status, field)
        assert _counts(db) == before, (field, raw[:200])

    before = _counts(db)

    for value in NON_FINITE:
        refused(_with(good, "1.joints_deg.2", value), 422, "body[1].joints_deg[2]")
        refused(_with(good, "2.displacement_mm.0", value), 422, "body[2].displacement_mm[0]")
    refused([{**good[0], "joints_deg": [0.0] * 20_000}], 422, "body[0].joints_deg")
    refused([{**good[0], "joints_deg": [0.0] * 5}], 422, "body[0].joints_deg")
    refused([{**good[0], "joints_deg": [0.0] * 7}], 422, "body[0].joints_deg")
    refused([good[0], {**good[1], "displacement_mm": [0.1, 0.2]}], 422, "body[1].displacement_mm")
    refused([{**good[0], "displacement_mm": [0.0, 0.0, 0.0, 0.0]}], 422, "body[0].displacement_mm")
    refused(
        [good[0], {**good[1], "displacement_mm": [0, -15.001, 0]}], 422, "body[1].displacement_mm"
    )
    refused([{**good[0], "target_id": 2_000_000_000}], 422, "body[0].target_id")
    refused([{**good[0], "target_id": 2**40}], 422, "body[0].target_id")
    refused([{**good[0], "target_id": "one"}], 422, "body[0].target_id")
    refused([{**good[0], "measured_at": "yesterday"}], 422, "body[0].measured_at")
    refused(json.dumps(good)[:-5], 422, "body")
    refused(b"\xff\xfe not json", 400, "body")
    refused("", 422, "body")
    refused({"readings": good}, 422, "body")
    # nested past the JSON parser's recursion limit: a 400, not a server error
    refused(b"[" * 50_000, 400, "body")
    refused(b"[" * 50_000 + b"]" * 50_000, 400, "body")
    refused(b'{"a":' * 20_000 + b"1" + b"}" * 20_000, 400, "body")
    # another job's target: not this job's
    make_job(small, world, cell="B", n=1)
    other = small.get("/api/v1/gateway/next-job", headers=world.auth("B")).json()
    before = _counts(db)  # B's job has its own (empty) session
    refused([{**good[0], "target_id": other["targets"][0]["target_id"]}], 422, "body[0].target_id")
    # bodies over the limit: declared, and streamed without a length (chunked)
    huge = json.dumps([good[0]] * (LIMIT // len(json.dumps(good[0])) + 10))
    problem = assert_problem(_raw(small, url, huge, gw), 413, "body")
    assert str(LIMIT) in problem["detail"] and "MULTICAL_MAX_BODY_BYTES" in problem["detail"]
    chunks = (huge[i : i + 4096].encode() for i in range(0, len(huge), 4096))
    r = small.post(url, content=chunks, headers=gw | {"Content-Type": "application/json"})
    assert_problem(r, 413, "body")
    assert _counts(db) == before
    # the key was never used up: the good batch is stored now, once
    assert _raw(small, url, json.dumps(good), gw).status_code == 201
    assert _counts(db)[:2] == (before[0] + 3, before[1] + 1)


def test_gateway_heartbeat_refuses_a_deeply_nested_body(small: TestClient, world: World) -> None:
    url = "/api/v1/gateway/heartbeat"
    for body in (b"[" * 50_000, b'{"s":' * 5_000 + b"1" + b"}" * 5_000):
        assert_problem(_raw(small, url, body, world.auth("A")), 400, "body")
    assert _raw(small, url, b'{"state": "idle"}', world.auth("A")).status_code == 200


def test_too_many_readings_per_post(client: TestClient, world: World, db: Session) -> None:
    make_job(client, world, n=1)
    offer = client.get("/api/v1/gateway/next-job", headers=world.auth("A")).json()
    before = _counts(db)
    body = readings_for(offer) * 10_001  # default MULTICAL_MAX_READINGS_PER_POST: 10 000
    r = client.post(
        f"/api/v1/gateway/jobs/{offer['job_id']}/readings",
        json=body,
        headers=world.auth("A") | {"Idempotency-Key": "many"},
    )
    assert "10000" in assert_problem(r, 413, "body")["detail"]
    assert _counts(db) == before


def test_session_upload_refuses_bad_input(
    small: TestClient, world: World, db: Session, simulated: tuple[dict[str, Any], Any]
) -> None:
    doc, _ = simulated
    op = world.auth("operator")
    body = {"cell_id": world.cells["A"].id, "kind": "calibration", "session": doc}
    before = _counts(db)

    def refused(raw: str | bytes, status: int, field: str) -> None:
        problem = assert_problem(_raw(small, "/api/v1/sessions", raw, op), status, None)
        assert problem["field"].startswith(field), (problem, field)
        assert _counts(db) == before, field

    def with_m(i: int, **change: Any) -> str:
        ms = [dict(m) for m in doc["measurements"]]
        ms[i].update(change)
        return json.dumps({**body, "session": {**doc, "measurements": ms}})

    m = "body.session.measurements"
    for value in NON_FINITE:
        refused(
            _with(body, "session.measurements.3.joints_deg.1", value), 422, f"{m}[3].joints_deg"
        )
        refused(
            _with(body, "session.measurements.0.displacement_mm.2", value),
            422,
            f"{m}[0].displacement_mm",
        )
        refused(_with(body, "session.rod.l2_mm", value), 422, "body.session.rod.l2_mm")
    refused(with_m(2, joints_deg=[0.0] * 5), 422, f"{m}[2].joints_deg")
    refused(with_m(2, joints_deg=[0.0] * 20_000), 422, f"{m}[2].joints_deg")
    refused(with_m(1, displacement_mm=[0.0, 0.1]), 422, f"{m}[1].displacement_mm")
    refused(with_m(1, displacement_mm=[0.0, 20.0, 0.0]), 422, f"{m}[1].displacement_mm")
    refused(with_m(4, position=6), 422, f"{m}[4].position")
    refused(with_m(4, position=0), 422, f"{m}[4].position")
    refused(json.dumps({**body, "cell_id": 2**40}), 422, "body.cell_id")
    refused(json.dumps({**body, "session": {**doc, "measurements": []}}), 422, f"{m}")
    refused(json.dumps(body)[:-10], 422, "body")
    refused(b"\x00\x01", 422, "body")
    # another kind beside the readings would be dropped without a word: refused, named
    tracker = {"points": [{"joints_deg": [0.0] * 6, "position_mm": [0.0, 0.0, 0.0]}]}
    refused(json.dumps({**body, "session": {**doc, "tracker": tracker}}), 422,
            "body.session.tracker")  # fmt: skip
    refused(json.dumps({**body, "session": {**doc, "constraints": {}}}), 422,
            "body.session.constraints")  # fmt: skip
    big = {**body, "session": {**doc, "measurements": doc["measurements"] * 2000}}
    r = _raw(small, "/api/v1/sessions", json.dumps(big), op)
    assert str(LIMIT) in assert_problem(r, 413, "body")["detail"]
    assert _counts(db) == before


def test_parameter_version_refuses_bad_input(
    small: TestClient, world: World, db: Session, simulated: tuple[Any, dict[str, Any]]
) -> None:
    _, result = simulated
    op = world.auth("operator")
    url = f"/api/v1/robots/{world.robots['A'].id}/parameter-versions"
    body = {"result": result}
    before = _counts(db)

    def refused(raw: str | bytes, status: int, field: str) -> None:
        problem = assert_problem(_raw(small, url, raw, op), status, None)
        assert problem["field"].startswith(field), (problem, field)
        assert _counts(db) == before, field

    for value in NON_FINITE:
        refused(_with(body, "result.robot.mdh.2.a_mm", value), 422, "body.result.robot.mdh")
    rows = result["robot"]["mdh"]
    short = {**result, "robot": {**result["robot"], "mdh": rows[:5]}}
    refused(json.dumps({"result": short}), 422, "body.result.robot.mdh")
    long = {**result, "robot": {**result["robot"], "mdh": rows * 10_000}}
    r = _raw(small, url, json.dumps({"result": long}), op)
    assert assert_problem(r, 413, "body")["field"] == "body"
    refused(json.dumps({"result": {"format": "multical.result/1"}}), 422, "body.result")
    refused(json.dumps({"result": []}), 422, "body.result")
    refused(json.dumps({**body, "session_id": 2**40}), 422, "body.session_id")
    refused(json.dumps({**body, "session_id": 123456}), 404, "body.session_id")
    refused(json.dumps(body)[:-3], 422, "body")
    assert _counts(db) == before
    assert _raw(small, url, json.dumps(body), op).status_code == 201  # the good one is stored


def test_nul_characters_are_refused_where_the_database_cannot_store_them(
    backend: str, client: TestClient, world: World, db: Session
) -> None:
    """PostgreSQL text cannot hold NUL: a 422 naming where it was, not a 500 (found by
    fuzzing); SQLite stores it."""
    op = world.auth("operator")
    r = client.post("/api/v1/tokens", json={"name": "ci\u0000x"}, headers=op)
    q = client.get("/api/v1/jobs", params={"state": "run\u0000ning"}, headers=op)
    login = client.post("/api/v1/auth/login", json={"username": "a\u0000", "password": "x"})
    assert_problem(q, 422, "query.state")  # a job state is one of JobState's, NUL or not
    if backend == "postgresql":
        assert "NUL" in assert_problem(r, 422, "body")["detail"]
        assert_problem(login, 422, "body")
    else:
        assert (r.status_code, login.status_code) == (201, 401)
