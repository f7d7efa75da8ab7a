"""One typed settings object, read once by the app factory (never at import time)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

DEVELOPMENT_SECRET = "development-only-secret-change-me"


class Settings(BaseSettings):
    """Environment variables ``MULTICAL_<NAME>`` (e.g. ``MULTICAL_DATABASE_URL``)."""

    model_config = SettingsConfigDict(env_prefix="MULTICAL_", extra="ignore")

    environment: Literal["development", "test", "production"] = "development"
    data_dir: Path = Path("data")
    # empty: an SQLite file ``multical.sqlite3`` in data_dir (WAL, foreign keys, busy timeout)
    database_url: str = ""
    secret_key: str = DEVELOPMENT_SECRET
    sqlite_busy_timeout_s: float = Field(default=30.0, gt=0)
    # the server's pool: db_pool_size connections kept, as many again twice over on demand;
    # requests beyond that many (pool_size * 3) wait for a session slot (app.db), holding no
    # thread. PostgreSQL: keep server + workers (each pool max(2, threads + 1) * 3) under its
    # max_connections (100 by default; 30 + 2 workers * 9 = 48 at the defaults)
    db_pool_size: int = Field(default=10, ge=1)
    session_lifetime_s: int = Field(default=12 * 3600, gt=0)
    session_cookie_secure: bool = False
    max_readings_per_post: int = Field(default=10_000, ge=1)
    heartbeat_timeout_s: float = Field(default=120.0, gt=0)
    # gateway tokens found valid are not looked up again for this long (s; 0: every request);
    # a revocation holds at once in the revoking process, in others when they hear it through
    # Redis, else within this (app.auth.gateway_cache)
    auth_cache_ttl_s: float = Field(default=30.0, ge=0, le=300)
    # request bodies above this get 413 (app.system.limits)
    max_body_bytes: int = Field(default=16 * 1024 * 1024, ge=1)
    # login throttling (app.auth.ratelimit): failures free per user (and per address) before
    # the next attempt waits first_delay_s, doubling per failure up to max_delay_s; counts
    # start again every forget_after_s. Its store: login_limit_url, else MULTICAL_QUEUE_URL's
    # Redis, else memory (per process)
    login_free_failures: int = Field(default=3, ge=1)
    login_free_failures_per_address: int = Field(default=15, ge=1)
    login_first_delay_s: float = Field(default=1.0, gt=0)
    login_max_delay_s: float = Field(default=30.0, gt=0, le=3600)
    login_forget_after_s: float = Field(default=900.0, gt=0)
    login_limit_url: str = ""
    # proxies whose X-Forwarded-For gives the client address (comma-separated IPs or CIDRs)
    trusted_proxies: str = ""
    # the task queue: empty = an SQLite file queue.sqlite3 in data_dir; or redis://HOST:PORT/DB
    queue_url: str = ""
    # embedded: `multical serve` runs the consumer in its process; external: `multical worker`
    worker: Literal["embedded", "external"] = "embedded"
    worker_threads: int = Field(default=2, ge=1, le=64)
    # the periodic recovery sweep (every minute) re-enqueues a planning/solving recalibration,
    # an active version's missing check set or a pending webhook once it has waited this long
    # (s); a consumer's start re-enqueues at once
    recover_after_s: float = Field(default=120.0, gt=0)
    # alarm webhooks (comma-separated URLs) besides each cell's own; POST JSON, retried
    webhook_urls: str = ""
    webhook_timeout_s: float = Field(default=5.0, gt=0)
    webhook_retries: int = Field(default=5, ge=0)
    # checks: one sensor reading's sd (mm) and the false-alarm rate of the noise floors
    check_sensor_sigma_mm: float = Field(default=0.003, gt=0)
    check_false_alarm_rate: float = Field(default=1e-3, gt=0, lt=1)
    # a check is overdue once this long past due (s)
    check_overdue_grace_s: float = Field(default=3600.0, ge=0)
    # the plant's clock (app.clock): empty = the system clock; else a multical.clock/1 file
    # shared with other processes (the demo's simulated time)
    clock_file: str = ""
    # tests only: the wall clock of connection liveness (sessions, tokens, heartbeats) from a
    # multical.clock/1 file at scale 1 the test advances past a timeout; empty = the system's
    wall_clock_file: str = ""
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    # the viser 3D view, proxied at /viser/ (app.viewer, docs/operations.md)  # viewer
    # viewer_url empty: `multical serve` runs `multical viewer` as its child; else the viewer
    # process's address (http://viewer:8010 in docker/compose.yaml). viewer_host/port: where
    # `multical viewer` listens (port 0 = any free port). viewer_secret: the key the proxy sends
    # and the viewer checks (empty: derived from secret_key; the child gets a fresh random one).
    # viewer_recheck_s: how often the viewer re-checks its clients' logins and data.
    viewer_enabled: bool = True
    viewer_url: str = ""
    viewer_host: str = "127.0.0.1"
    viewer_port: int = Field(default=0, ge=0, le=65535)
    viewer_secret: str = ""
    viewer_recheck_s: float = Field(default=1.0, gt=0)

    @model_validator(mode="after")
    def _no_default_secret_outside_development(self) -> Settings:
        if self.environment != "development" and self.secret_key == DEVELOPMENT_SECRET:
            raise ValueError(
                "MULTICAL_SECRET_KEY: set a secret of your own outside development "
                f"(MULTICAL_ENVIRONMENT={self.environment})"
            )
        if len(self.secret_key) < 16:
            raise ValueError("MULTICAL_SECRET_KEY: use at least 16 characters")
        if self.environment == "production" and self.wall_clock_file:
            # it moves the clock of login sessions, token expiry and heartbeats
            raise ValueError("MULTICAL_WALL_CLOCK_FILE: a test's setting; unset it in production")
        return self

    @property
    def resolved_database_url(self) -> str:
        """The SQLAlchemy URL: MULTICAL_DATABASE_URL, else the SQLite file in data_dir."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'multical.sqlite3').resolve()}"
