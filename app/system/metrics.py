"""Prometheus metrics, one registry per app (several apps may live in one test process)."""

from __future__ import annotations

import re
import time
from collections.abc import Sequence

from fastapi import FastAPI
from fastapi.routing import iter_route_contexts
from prometheus_client import CollectorRegistry, Counter, Histogram
from starlette.routing import BaseRoute
from starlette.types import ASGIApp, Message, Receive, Scope, Send


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "multical_http_requests_total",
            "HTTP requests by route template, method and status",
            ["route", "method", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "multical_http_request_duration_seconds",
            "HTTP request duration by route template",
            ["route"],
            registry=self.registry,
        )
        self.readings = Counter(
            "multical_readings_ingested_total",
            "readings stored from gateways (retries not counted)",
            registry=self.registry,
        )


class MeasureRequests:
    """Counts and times every HTTP request by route template, as pure ASGI middleware (like
    ``limits.BodyLimit``): ``@app.middleware("http")`` adds a task group and a body stream
    to every request."""

    def __init__(self, app: ASGIApp, metrics: Metrics, routes: Sequence[BaseRoute] = ()) -> None:
        self.app, self.metrics, self.routes = app, metrics, routes
        self._templates: list[tuple[re.Pattern[str], str, frozenset[str]]] | None = None

    def _template(self, scope: Scope) -> str:
        """The route template the router set; for an answer given before routing (a 401 or 413
        from ``limits.BodyLimit`` before the body is read), the template the path matches."""
        route = scope.get("route")
        if route is not None:
            return str(getattr(route, "path", "unmatched"))
        if self._templates is None:  # once: every route's compiled path, included routers too
            self._templates = [
                (ctx.route.path_regex, str(ctx.path), frozenset(ctx.methods))
                for ctx in iter_route_contexts(self.routes)
                if ctx.methods and hasattr(ctx.route, "path_regex")  # endpoints, not mounts
            ]
        path, method = scope.get("path", ""), scope.get("method", "")
        return next(
            (t for rx, t, methods in self._templates if method in methods and rx.match(path)),
            "unmatched",
        )

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500  # unless a response starts: an exception escaped the app

        async def send_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            template = self._template(scope)
            self.metrics.requests.labels(template, scope["method"], str(status)).inc()
            self.metrics.latency.labels(template).observe(time.perf_counter() - start)


def install(app: FastAPI, metrics: Metrics) -> None:
    app.add_middleware(MeasureRequests, metrics=metrics, routes=app.router.routes)
