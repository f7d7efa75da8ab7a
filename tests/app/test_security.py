"""Login rate limiting (the lockout-resistant scheme of app/auth/ratelimit.py), cookie
attributes, secrets kept out of the server's log, and the audit
trail of token and user changes and of rejections. (Every route refusing missing and wrong
credentials, CSRF on every unsafe route and gateway scoping: test_authorization.py.)"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from apphelp import assert_problem
from appworld import World, test_settings
from fastapi.testclient import TestClient
from limits.storage import MemoryStorage
from livehelp import Server, arrange, reading, running_job
from sqlalchemy import Connection, Engine, select
from sqlalchemy.orm import Session, sessionmaker

import multical
from app.auth.ratelimit import LoginLimiter, storage_url
from app.errors import ProblemError
from app.models import AuditEntry
from app.settings import Settings
from multical.simulate import simulate_session


def _login(client: Any, user: str, password: str, headers: dict[str, str] | None = None) -> Any:
    body = {"username": user, "password": password}
    return client.post("/api/v1/auth/login", json=body, headers=headers)


def test_a_pair_is_limited_before_the_password(client: TestClient, world: World) -> None:
    for _ in range(10):
        assert_problem(_login(client, "operator", "wrong"), 401, "body.password")
    # the right password no longer helps from here: 429 with Retry-After, no hash computed
    r = _login(client, "operator", "password-operator")
    problem = assert_problem(r, 429, "body.username")
    assert 1 <= int(r.headers["Retry-After"]) <= 300
    assert "10 failed logins for user 'operator' from testclient" in problem["detail"]
    # only that pair: another user from this address is not affected
    assert _login(client, "viewer", "password-viewer").status_code == 200
    # bearer tokens are not affected
    assert client.get("/api/v1/auth/me", headers=world.auth("operator")).status_code == 200
    # X-Forwarded-For is not trusted by default: it does not make a new pair
    r = _login(client, "operator", "password-operator", {"X-Forwarded-For": "10.9.9.9"})
    assert_problem(r, 429, "body.username")


def _limiter(**kw: Any) -> LoginLimiter:
    return LoginLimiter(MemoryStorage(), max_failures=3, max_shared=6, **kw)


def _refused(limiter: LoginLimiter, user: str, address: str) -> str | None:
    try:
        limiter.check(user, address)
    except ProblemError as exc:
        assert exc.status == 429 and int((exc.headers or {})["Retry-After"]) >= 1
        return exc.field
    return None


def test_guessing_a_username_does_not_lock_its_user_out() -> None:
    limiter = _limiter()
    limiter.succeeded("admin", "10.0.0.5")  # the admin's own workstation: known
    for i in range(6):  # an attacker spread over addresses, 2 guesses each
        for _ in range(2):
            limiter.failed("Admin", f"192.0.2.{i}")
    assert _refused(limiter, "admin", "192.0.2.77") == "body.username"  # unknown address
    assert _refused(limiter, "admin", "10.0.0.5") is None  # known: gets to the password
    assert _refused(limiter, "bob", "192.0.2.77") is None  # other users untouched


def test_failures_behind_one_address_do_not_lock_out_its_known_users() -> None:
    limiter = _limiter()
    limiter.succeeded("carol", "203.0.113.1")  # carol works behind this NAT address
    for i in range(6):
        limiter.failed(f"user{i}", "203.0.113.1")  # someone there sprays usernames
    assert _refused(limiter, "dave", "203.0.113.1") == "request"  # unknown here: limited
    assert _refused(limiter, "carol", "203.0.113.1") is None
    assert _refused(limiter, "dave", "198.51.100.1") is None  # elsewhere: not limited


def test_a_known_address_keeps_its_own_pair_limit() -> None:
    limiter = _limiter()
    limiter.succeeded("carol", "203.0.113.1")
    for _ in range(3):
        limiter.failed("carol", "203.0.113.1")
    assert _refused(limiter, "carol", "203.0.113.1") == "body.username"
    limiter.succeeded("carol", "203.0.113.2")  # a success elsewhere clears only that pair
    assert _refused(limiter, "carol", "203.0.113.1") == "body.username"


def test_the_store_is_the_queues_redis_when_there_is_one() -> None:
    base: dict[str, Any] = {"environment": "test", "secret_key": "test-secret-0123456789abcdef"}
    assert storage_url(Settings(**base)) == "memory://"
    redis = "redis://127.0.0.1:6379/12"
    assert storage_url(Settings(**base, queue_url=redis)) == redis
    own = "redis://127.0.0.1:6379/13"
    assert storage_url(Settings(**base, queue_url=redis, login_limit_url=own)) == own


@pytest.fixture
def secure_client(
    database_url: str, connection: Connection, engine: Engine
) -> Iterator[TestClient]:
    """The conftest client with MULTICAL_SESSION_COOKIE_SECURE=true."""
    from app.db import Database
    from app.main import create_app

    database = Database(engine)
    bound = sessionmaker(
        bind=connection, join_transaction_mode="create_savepoint", expire_on_commit=False
    )
    database.read_sessions = database.write_sessions = bound
    app = create_app(test_settings(database_url, session_cookie_secure=True), database)
    with TestClient(app) as c:
        yield c


def _set_cookies(response: Any) -> dict[str, str]:
    return {c.split("=", 1)[0]: c for c in response.headers.get_list("set-cookie")}


def test_login_cookies_are_httponly_and_samesite(client: TestClient, world: World) -> None:
    assert not _set_cookies(_login(client, "viewer", "wrong"))  # a refusal sets no cookie
    cookies = _set_cookies(_login(client, "viewer", "password-viewer"))
    session, csrf = cookies["multical_session"], cookies["multical_csrf"]
    assert re.search(r"(?i); httponly", session) and re.search(r"(?i)samesite=lax", session)
    assert not re.search(r"(?i)httponly", csrf) and re.search(r"(?i)samesite=lax", csrf)
    assert not re.search(r"(?i); secure", session)  # the default: plain HTTP


def test_cookies_are_secure_when_set(secure_client: TestClient, world: World) -> None:
    cookies = _set_cookies(_login(secure_client, "viewer", "password-viewer"))
    assert all(re.search(r"(?i); secure", c) for c in cookies.values()) and len(cookies) == 2


@pytest.fixture(scope="module")
def result_doc() -> dict[str, Any]:
    session, _ = simulate_session(per_position=4, seed=7)
    return multical.calibrate(session).to_dict()


def test_token_user_and_rejection_changes_are_audited(
    client: TestClient, world: World, db: Session, result_doc: dict[str, Any]
) -> None:
    admin, op = world.auth("admin"), world.auth("operator")
    r = client.post(
        "/api/v1/users", json={"username": "eve", "password": "s3cret-pass!"}, headers=admin
    )
    uid = r.json()["id"]
    client.patch(
        f"/api/v1/users/{uid}", json={"role": "operator", "password": "n3w-pass!!"}, headers=admin
    )
    token = client.post("/api/v1/tokens", json={"name": "ci"}, headers=op).json()
    client.delete(f"/api/v1/tokens/{token['id']}", headers=op)
    url = f"/api/v1/robots/{world.robots['A'].id}/parameter-versions"
    version = client.post(url, json={"result": result_doc}, headers=op).json()
    client.post(f"/api/v1/parameter-versions/{version['id']}/reject", headers=op)
    entries = list(db.scalars(select(AuditEntry).order_by(AuditEntry.id)))
    got = [(e.action, e.actor_user_id, e.entity_id) for e in entries]
    assert got[-5:] == [
        ("user.create", world.users["admin"].id, uid),
        ("user.update", world.users["admin"].id, uid),
        ("api_token.create", world.users["operator"].id, token["id"]),
        ("api_token.revoke", world.users["operator"].id, token["id"]),
        ("parameter_version.reject", world.users["operator"].id, version["id"]),
    ]
    assert entries[-4].details == {
        "role": ["viewer", "operator"],
        "password": "changed",
        "sessions_ended": 0,
    }
    text = repr([e.details for e in entries])
    for secret in ("s3cret-pass!", "n3w-pass!!", token["token"], *world.tokens.values()):
        assert secret not in text
    page = client.get("/api/v1/audit", headers=admin).json()
    assert page["items"][0]["action"] == "parameter_version.reject"


def test_secrets_never_reach_the_log(tmp_path: Path) -> None:
    """A live server at --log-level debug: log in (and fail to), use session, API and gateway
    tokens, make tokens; then no password, token, cookie or CSRF value is in its log."""
    from appdbs import new_database

    from app.migrate import upgrade

    url = new_database("sqlite", tmp_path)
    upgrade(url)
    world = arrange(url)
    secrets = [*world.tokens.values(), *world.gateway.values(), "password-admin", "wrong-guess-77"]
    with Server(url, tmp_path, log_level="debug") as server:
        base = server.url
        with httpx.Client(base_url=base) as browser:
            assert _login(browser, "admin", "wrong-guess-77").status_code == 401
            r = _login(browser, "admin", "password-admin")
            assert r.status_code == 200
            csrf = r.json()["csrf_token"]
            secrets += [csrf, browser.cookies["multical_session"]]
            made = browser.post(
                "/api/v1/tokens", json={"name": "x"}, headers={"X-CSRF-Token": csrf}
            )
            assert made.status_code == 201
            secrets.append(made.json()["token"])
            cell = world.cells["A"]
            gw = browser.post(
                f"/api/v1/cells/{cell}/gateway-tokens", json={}, headers={"X-CSRF-Token": csrf}
            )
            secrets.append(gw.json()["token"])
            assert browser.get("/api/v1/auth/me").status_code == 200
        headers = {"Authorization": f"Bearer {made.json()['token']}"}
        assert httpx.get(base + "/api/v1/users", headers=headers).status_code == 200
        offer = running_job(base, world, "A", 2)
        r = httpx.post(
            f"{base}/api/v1/gateway/jobs/{offer['job_id']}/readings",
            json=[reading(t["target_id"], k) for k, t in enumerate(offer["targets"])],
            headers=world.auth("A") | {"Idempotency-Key": "log-test"},
        )
        assert r.status_code == 201
        bad = httpx.get(
            base + "/api/v1/cells", headers={"Authorization": "Bearer mco_leaked-guess"}
        )
        assert bad.status_code == 401
        secrets.append("mco_leaked-guess")
    log = server.log.read_text()
    assert "GET /api/v1/users" in log  # the log is not empty: requests are logged
    for secret in secrets:
        assert secret not in log, f"a secret ({secret[:6]}...) is in the server log"
