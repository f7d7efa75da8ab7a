"""Security headers on every answer (pages, API, static files, errors), as pure ASGI.

The dashboard runs under a strict Content-Security-Policy: its only script is
``/static/app.js`` and its only style sheet ``/static/app.css``, both served by the app (it
works offline); no inline script or style. Pages cannot be framed by anyone
(``frame-ancestors 'none'`` and ``X-Frame-Options: DENY``: the approve and activate buttons
cannot be clickjacked); MIME sniffing is off; the Referer leaves only for this origin.

Two families of pages are not ours and need more:
- ``/viser/`` (the viser 3D client): one self-contained page that decompresses and injects
  its own script and styles (WebAssembly) and evaluates strings as code, so it needs
  ``'unsafe-inline'``, ``'unsafe-eval'`` and ``'wasm-unsafe-eval'``; it is framed by our
  robot and job pages, so ``frame-ancestors 'self'`` and ``SAMEORIGIN``. It holds no
  buttons that change anything.
- ``/docs`` and ``/redoc`` (Swagger UI and ReDoc, served by the app through
  ``fastapi-offline`` from ``/static-offline-docs/``): an inline bootstrap script, no network.
"""

from __future__ import annotations

from starlette.types import ASGIApp, Message, Receive, Scope, Send

STRICT = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
    "font-src 'self'; connect-src 'self'; frame-src 'self'; object-src 'none'; "
    "base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)
VIEWER = (
    "default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval'; "
    "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
    "connect-src 'self' data: blob:; worker-src 'self' blob:; object-src 'none'; "
    "base-uri 'none'; form-action 'self'; frame-ancestors 'self'"
)
API_DOCS = (
    "default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data:; connect-src 'self'; worker-src 'self' blob:; object-src 'none'; "
    "base-uri 'none'; frame-ancestors 'none'"
)
COMMON = [
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"same-origin"),
]


def policy(path: str) -> tuple[str, str]:
    """(Content-Security-Policy, X-Frame-Options) for a path."""
    if path == "/viser" or path.startswith("/viser/"):
        return VIEWER, "SAMEORIGIN"
    if path in ("/docs", "/redoc", "/docs/oauth2-redirect"):
        return API_DOCS, "DENY"
    return STRICT, "DENY"


class SecurityHeaders:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        csp, frames = policy(scope.get("path", ""))
        extra = [
            (b"content-security-policy", csp.encode()),
            (b"x-frame-options", frames.encode()),
            *COMMON,
        ]

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                names = {k.lower() for k, _ in message.get("headers", [])}
                message["headers"] = list(message.get("headers", [])) + [
                    (k, v) for k, v in extra if k not in names
                ]
            await send(message)

        await self.app(scope, receive, send_with_headers)
