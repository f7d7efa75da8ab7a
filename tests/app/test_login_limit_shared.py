"""Two API processes (real ``multical serve``) on one database share the login
limit through Redis (``limits``), and honour X-Forwarded-For only from a trusted proxy."""

from __future__ import annotations

import secrets
from pathlib import Path

import httpx
import pytest
from liveserver import LiveServer, multical

REDIS = "redis://127.0.0.1:6379/13"  # this test's own Redis database; keys expire by window
PASSWORD = "Quartz-Falcon-93"


def _login(url: str, user: str, password: str, forwarded_for: str) -> httpx.Response:
    return httpx.post(
        url + "/api/v1/auth/login",
        json={"username": user, "password": password},
        headers={"X-Forwarded-For": forwarded_for},
        timeout=60,
    )


@pytest.mark.slow  # 18 s of the default run (CI runs it in test-slow)
def test_two_api_processes_share_the_login_limit(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'multical.sqlite3'}"
    env = {
        "MULTICAL_LOGIN_LIMIT_URL": REDIS,
        "MULTICAL_LOGIN_MAX_FAILURES": "6",
        "MULTICAL_TRUSTED_PROXIES": "127.0.0.1",
        "MULTICAL_VIEWER_ENABLED": "false",
    }
    for name in ("one", "two"):
        (tmp_path / name).mkdir()
    one = LiveServer(url, tmp_path / "one", extra_env=env)
    try:
        two = LiveServer(url, tmp_path / "two", extra_env=env)
        try:
            user = "u" + secrets.token_hex(6)  # no other run's counts in the shared Redis
            multical(one.env, "admin", "create-user", user, "--password-stdin", stdin=PASSWORD)
            # three failures on each process: six for the pair (user, 198.51.100.7) in all
            for server in (one, two, one, two, one, two):
                r = _login(server.url, user, "wrong", "198.51.100.7")
                assert r.status_code == 401, r.text
            for server in (one, two):  # each process counted the other's failures
                r = _login(server.url, user, PASSWORD, "198.51.100.7")
                assert r.status_code == 429 and "6 failed logins" in r.json()["detail"], r.text
            # the address is the one the trusted proxy forwarded: another client gets in
            assert _login(two.url, user, PASSWORD, "198.51.100.8").status_code == 200
        finally:
            two.stop()
    finally:
        one.stop()
