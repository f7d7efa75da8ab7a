"""The app factory: settings are read here, once."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi_offline import FastAPIOffline
from uvicorn.middleware.proxy_headers import ProxyHeadersMiddleware

from app import clock as clock_mod
from app import errors
from app.alarms.endpoints import router as alarms_router
from app.auth import ratelimit
from app.auth.endpoints import router as auth_router
from app.auth.gateway_cache import GatewayPrincipals, RevocationListener
from app.dashboard.mount import install as install_dashboard  # dashboard
from app.db import Database, make_engine
from app.gateway.endpoints import router as gateway_router
from app.jobs.endpoints import router as jobs_router
from app.monitoring.endpoints import router as monitoring_router
from app.programs.endpoints import router as programs_router
from app.queue import Queue
from app.recalibration.endpoints import router as recalibrations_router
from app.robots.endpoints import router as robots_router
from app.schedules.endpoints import router as schedules_router
from app.sessions.endpoints import router as sessions_router
from app.settings import Settings
from app.system import headers, limits, redact
from app.system import metrics as metrics_mod
from app.system.endpoints import router as system_router
from app.viewer.endpoints import install as install_viewer  # viewer

# open routes: everything else needs credentials (tests/app/test_authorization.py checks it)
OPEN_PATHS = frozenset(
    {
        "/api/v1/auth/login",
        "/healthz",
        "/metrics",
        "/docs",
        "/docs/oauth2-redirect",
        "/redoc",
        "/openapi.json",
    }
)


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """The embedded default runs the task consumer in this process (MULTICAL_WORKER)."""
    settings: Settings = app.state.settings
    queue: Queue = app.state.queue
    consumer = None
    principals: GatewayPrincipals = app.state.gateway_principals
    listener = (
        RevocationListener(principals, principals.redis_url).start()
        if principals.redis_url
        else None
    )
    if settings.worker == "embedded":
        # only the embedded worker runs the recovery sweep in this process
        from app.system.tasks import recover

        recover(queue.context)
        consumer = queue.consumer(settings.worker_threads, embedded=True)
        consumer.start()
    try:
        yield
    finally:
        if consumer is not None:
            consumer.stop(graceful=True)
        if listener is not None:
            listener.stop()


def create_app(
    settings: Settings | None = None,
    database: Database | None = None,
    clock: clock_mod.Clock | None = None,
) -> FastAPI:
    settings = settings or Settings()
    redact.install()  # before anything logs: no credential in any log (app.system.redact)
    clock = clock or clock_mod.from_file(settings.clock_file)
    clock_mod.install(clock)  # the plant's time for this process (app.clock)
    clock_mod.install_wall(clock_mod.wall_from_file(settings.wall_clock_file))
    # FastAPIOffline: /docs and /redoc with Swagger UI / ReDoc served by the app itself (the
    # service works offline; FastAPI's default pages load them from a CDN)
    app = FastAPIOffline(
        lifespan=lifespan,
        title="MultiCal monitoring service",
        version="0.1.0",
        description="Cells, robots, sessions, parameter versions, and the gateway contract "
        "(docs/gateway.md). Errors are RFC 9457 problem+json naming the field.",
        responses=errors.PROBLEM_RESPONSES,
    )
    app.state.settings = settings
    app.state.clock = clock
    app.state.database = database or Database(
        make_engine(
            settings.resolved_database_url,
            busy_timeout_s=settings.sqlite_busy_timeout_s,
            pool_size=settings.db_pool_size,
        )
    )
    app.state.metrics = metrics_mod.Metrics()
    shared = ratelimit.storage_url(settings)  # Redis for API replicas (app.auth.gateway_cache)
    app.state.gateway_principals = GatewayPrincipals(
        settings.auth_cache_ttl_s, redis_url="" if shared == "memory://" else shared
    )
    app.state.queue = Queue(settings)
    errors.install(app)
    limits.install(app, settings.max_body_bytes, settings.max_readings_per_post, OPEN_PATHS)
    metrics_mod.install(app, app.state.metrics)
    if settings.trusted_proxies:  # the client address from X-Forwarded-For, theirs only
        app.add_middleware(ProxyHeadersMiddleware, trusted_hosts=settings.trusted_proxies)
    app.add_middleware(headers.SecurityHeaders)  # outermost: on every answer, errors too
    for router in (
        gateway_router,  # first: the hot path, matched before the other routes are tried
        system_router,
        auth_router,
        robots_router,
        sessions_router,
        jobs_router,
        schedules_router,
        monitoring_router,
        alarms_router,
        recalibrations_router,
        programs_router,
    ):
        app.include_router(router)
    install_viewer(app, settings)  # viewer
    install_dashboard(app)  # dashboard: pages mounted last, matching only their own paths
    return app


def factory() -> FastAPI:
    """For ``uvicorn --factory app.main:factory``: settings from the environment."""
    return create_app(Settings())
