"""Open redirects and security headers in a real chromium against a real server: after
logging in the browser stays on this origin whatever ``next`` says (the server's check and the page
script's check, each on its own), and every page, API answer, static file and error carries
the security headers, with the dashboard working under its Content-Security-Policy."""

from __future__ import annotations

from typing import Any
from urllib.parse import quote, urlsplit

import httpx
import pytest

from app.auth.redirects import same_origin_path
from tests.support.dashboard import ADMIN, PASSWORD, Fleet

# a deadline only a hung server reaches: the first /openapi.json builds the schema (0.5 s of
# CPU idle), which on a machine with every core busy took over httpx's default 5 s
DEADLINE_S = 120.0

pytestmark = pytest.mark.browser

HOSTILE_NEXT = [
    "/\\evil.example/x",  # the issue's /%5Cevil.example/x
    "/\t/evil.example/x",
    "/\n/evil.example/x",
    "\t//evil.example/x",
    " /\\evil.example/x",
    "//evil.example/x",
    "\\\\evil.example/x",
    "/\\\\evil.example/x",
    "https://evil.example/x",
    "http:evil.example/x",
    "javascript:alert(1)",
    "/\x00/evil.example",
]


def _fence(page: Any) -> list[str]:
    """Any request to another host is answered here (there is no network) and recorded."""
    left: list[str] = []

    def handle(route: Any) -> None:
        left.append(route.request.url)
        route.fulfill(status=200, content_type="text/html", body="<h1>evil</h1>")

    page.context.route(lambda url: urlsplit(url).hostname not in ("127.0.0.1",), handle)
    return left


def _log_in_with_form(page: Any) -> None:
    page.get_by_label("User name").fill(ADMIN)
    page.get_by_label("Password").fill(PASSWORD)
    page.get_by_role("button", name="Log in").click()
    page.wait_for_url(lambda url: "/login" not in url)


def _login_to(page: Any, path: str) -> None:
    page.goto("/login?next=" + quote(path, safe=""))
    _log_in_with_form(page)
    assert page.url.endswith(path), (page.url, path)


@pytest.mark.parametrize("target", HOSTILE_NEXT)
def test_login_never_leaves_the_origin(page: Any, fleet: Fleet, target: str) -> None:
    left = _fence(page)
    page.goto("/login?next=" + quote(target, safe=""))
    assert page.locator("#login-form").get_attribute("data-next") == "/"
    _log_in_with_form(page)
    assert urlsplit(page.url).netloc == urlsplit(fleet.url).netloc, page.url
    assert urlsplit(page.url).path == "/" and not left, (page.url, left)


@pytest.mark.parametrize("target", HOSTILE_NEXT[:6])
def test_the_page_script_checks_next_itself(page: Any, fleet: Fleet, target: str) -> None:
    """Even if the server let one through, app.js parses data-next with the browser's URL
    parser and goes only to a path of this origin."""
    left = _fence(page)
    page.goto("/login")
    page.locator("#login-form").evaluate("(f, t) => { f.dataset.next = t; }", target)
    _log_in_with_form(page)
    assert urlsplit(page.url).netloc == urlsplit(fleet.url).netloc and not left, (page.url, left)


def test_a_same_origin_next_still_works(page: Any, fleet: Fleet) -> None:
    _login_to(page, f"/robots/{fleet.robots['cell-1']}?tab=versions")


@pytest.mark.parametrize("target", HOSTILE_NEXT)
def test_same_origin_path_refuses(target: str) -> None:
    assert same_origin_path(target) == "/"


@pytest.mark.parametrize(
    "target", ["/", "/alarms?state=all", "/robots/3#versions", "/%5Cx", "/a/b/../c"]
)
def test_same_origin_path_keeps(target: str) -> None:
    assert same_origin_path(target) == target


def test_a_logged_in_browser_is_redirected_only_to_this_origin(fleet: Fleet) -> None:
    with httpx.Client(base_url=fleet.url, timeout=DEADLINE_S) as c:
        r = c.post("/api/v1/auth/login", json={"username": ADMIN, "password": PASSWORD})
        assert r.status_code == 200
        for target in HOSTILE_NEXT:
            r = c.get("/login", params={"next": target})
            assert r.status_code == 303 and r.headers["location"] == "/", (target, r.headers)


STRICT_PAGES = [
    "/login",
    "/",
    "/robots/{robot}",
    "/alarms",
    "/jobs",
    "/sessions",
    "/sessions/{session}",
    "/tokens",
    "/admin/users",
    "/admin/tokens",
    "/robots/999999",  # a page's 404
]


def _assert_headers(r: httpx.Response, framed_by_self: bool = False) -> None:
    where = (r.request.method, str(r.request.url), r.status_code)
    csp = r.headers.get("content-security-policy", "")
    assert r.headers.get("x-content-type-options") == "nosniff", where
    assert r.headers.get("referrer-policy") == "same-origin", where
    if framed_by_self:
        assert "frame-ancestors 'self'" in csp and r.headers["x-frame-options"] == "SAMEORIGIN"
    else:
        assert "frame-ancestors 'none'" in csp, where
        assert r.headers.get("x-frame-options") == "DENY", where


def test_every_answer_has_the_security_headers(fleet: Fleet) -> None:
    fmt = {"robot": fleet.robots["cell-1"], "session": fleet.sessions["calibration"]}
    with httpx.Client(base_url=fleet.url, timeout=DEADLINE_S) as anon:
        for path in [*STRICT_PAGES, "/static/app.js", "/static/app.css", "/healthz"]:
            _assert_headers(anon.get(path.format(**fmt)))  # redirects to /login included
        _assert_headers(anon.get("/api/v1/cells"))  # 401 problem+json
        _assert_headers(anon.post("/api/v1/auth/login", json={}))  # 422
        _assert_headers(anon.get("/docs"))
        _assert_headers(anon.get("/openapi.json"))
        _assert_headers(anon.get("/no/such/thing"))  # 404
    with httpx.Client(base_url=fleet.url, timeout=DEADLINE_S) as browser:
        browser.post("/api/v1/auth/login", json={"username": ADMIN, "password": PASSWORD})
        for path in STRICT_PAGES[1:]:
            r = browser.get(path.format(**fmt))
            assert r.status_code in (200, 404), (path, r.status_code)
            _assert_headers(r)
            csp = r.headers["content-security-policy"]
            assert "script-src 'self';" in csp and "unsafe-inline" not in csp, path
            assert "<script>" not in r.text and " on" + "click=" not in r.text, path
        _assert_headers(browser.get("/viser/"), framed_by_self=True)
    with fleet.client() as api:
        _assert_headers(api.get("/api/v1/cells"))
        _assert_headers(api.post("/api/v1/cells", json={}))  # 422


@pytest.mark.parametrize("path", STRICT_PAGES[1:-1])
def test_pages_work_under_the_policy(page: Any, fleet: Fleet, path: str) -> None:
    """No CSP violation while a page loads and its script runs (polling included), and no
    request leaves the app: everything is served by it."""
    fmt = {"robot": fleet.robots["cell-1"], "session": fleet.sessions["calibration"]}
    path = path.format(**fmt)
    outside: list[str] = []

    def refuse(route: Any) -> None:
        outside.append(route.request.url)
        route.abort()

    page.context.route(lambda url: urlsplit(url).hostname != "127.0.0.1", refuse)
    violations: list[str] = []
    page.on(
        "console",
        lambda m: violations.append(m.text) if "Content Security Policy" in m.text else None,
    )
    page.on("pageerror", lambda e: violations.append(str(e)))  # e.g. an eval refused
    _login_to(page, path)
    page.evaluate("() => new Promise(r => setTimeout(r, 0))")  # let deferred handlers run
    assert page.locator("h1").count() == 1
    assert not violations and not outside, (path, violations, outside)


def test_api_docs_are_served_offline(page: Any, fleet: Fleet) -> None:
    """/docs (Swagger UI) loads and renders the API with every asset from the app."""
    outside: list[str] = []

    def refuse(route: Any) -> None:
        outside.append(route.request.url)
        route.abort()

    page.context.route(lambda url: urlsplit(url).hostname != "127.0.0.1", refuse)
    violations: list[str] = []
    page.on(
        "console",
        lambda m: violations.append(m.text) if "Content Security Policy" in m.text else None,
    )
    page.goto(fleet.url + "/docs")
    page.locator(".opblock-tag").first.wait_for(timeout=120_000)  # the API's sections drawn
    assert not outside and not violations, (outside, violations)
