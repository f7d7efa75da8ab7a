"""Login rate limiting that an attacker cannot turn against other people (the ``limits``
library: moving windows in Redis when configured, so every API process shares them; in this
process's memory for the embedded default).

Failed logins (401) are counted under three keys, each in a moving window of
``MULTICAL_LOGIN_WINDOW_S``:

- the pair (username, client address): ``MULTICAL_LOGIN_MAX_FAILURES`` failures, then 429
  for that pair only. Guessing one user's password from one address stops there; the user
  logging in from anywhere else is not affected.
- the address alone and the username alone: ``MULTICAL_LOGIN_MAX_FAILURES_SHARED`` (five
  times as many by default), against one address trying many users and many addresses
  trying one user. These do not stop a login from a *known* address: one where this user
  logged in successfully within ``MULTICAL_LOGIN_KNOWN_FOR_S`` (30 days). So an attacker
  who knows a username can lock it out only at addresses the user has never logged in from,
  and many failures behind one NAT address do not lock out the people who work there.

Checked before the password (a refused attempt costs no hash); a success clears its pair and
marks the address known for the user. The client address is the peer's, or with
``MULTICAL_TRUSTED_PROXIES`` the one a trusted proxy put in ``X-Forwarded-For``
(app.main installs uvicorn's proxy-headers middleware for exactly those; ``multical serve``
trusts no proxy by default, not even loopback).

Storage: ``MULTICAL_LOGIN_LIMIT_URL`` (e.g. ``redis://host:6379/2``), else the Redis of
``MULTICAL_QUEUE_URL`` when that is one, else ``memory://``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from contextlib import contextmanager

from fastapi import FastAPI, Request
from limits import RateLimitItem, RateLimitItemPerSecond
from limits.storage import Storage, storage_from_string
from limits.strategies import MovingWindowRateLimiter

from app.errors import ProblemError
from app.settings import Settings

NAMESPACE = "multical-login"


def storage_url(settings: Settings) -> str:
    if settings.login_limit_url:
        return settings.login_limit_url
    if settings.queue_url.startswith(("redis://", "rediss://", "unix://")):
        return settings.queue_url
    return "memory://"


class LoginLimiter:
    def __init__(
        self,
        storage: Storage,
        max_failures: int = 10,
        max_shared: int = 50,
        window_s: float = 300.0,
        known_for_s: float = 30 * 86400.0,
        namespace: str = NAMESPACE,
    ) -> None:
        self.storage, self.namespace = storage, namespace
        self.window = MovingWindowRateLimiter(storage)
        seconds = max(1, math.ceil(window_s))
        self.pair_limit: RateLimitItem = RateLimitItemPerSecond(max_failures, seconds)
        self.shared_limit: RateLimitItem = RateLimitItemPerSecond(max_shared, seconds)
        self.known_for_s = max(1, math.ceil(known_for_s))

    def _keys(self, username: str, address: str) -> dict[str, tuple[str, ...]]:
        user = username.lower()
        return {
            "pair": (self.namespace, "pair", user, address),
            "address": (self.namespace, "address", address),
            "user": (self.namespace, "user", user),
        }

    def _known_key(self, username: str, address: str) -> str:
        return f"{self.namespace}/known/{username.lower()}/{address}"

    def known(self, username: str, address: str) -> bool:
        return bool(self.storage.get(self._known_key(username, address)))

    def check(self, username: str, address: str) -> None:
        """429 naming what is limited, with Retry-After; nothing counted."""
        keys = self._keys(username, address)
        limited = [("pair", self.pair_limit)]
        if not self.known(username, address):
            limited += [("address", self.shared_limit), ("user", self.shared_limit)]
        for what, limit in limited:
            if not self.window.test(limit, *keys[what]):
                reset = self.window.get_window_stats(limit, *keys[what]).reset_time
                retry = max(1, math.ceil(reset - time.time()))
                raise ProblemError(
                    429,
                    _refusal(what, username, address, limit, retry),
                    field="body.username" if what != "address" else "request",
                    headers={"Retry-After": str(retry)},
                )

    def failed(self, username: str, address: str) -> None:
        for key in self._keys(username, address).values():
            self.window.hit(self.pair_limit if key[1] == "pair" else self.shared_limit, *key)

    def succeeded(self, username: str, address: str) -> None:
        self.window.clear(self.pair_limit, *self._keys(username, address)["pair"])
        known = self._known_key(username, address)
        self.storage.clear(known)
        self.storage.incr(known, self.known_for_s)

    @contextmanager
    def attempt(self, username: str, address: str) -> Iterator[None]:
        """Around a login: refuse if limited; count a 401 from inside as a failure."""
        self.check(username, address)
        try:
            yield
        except ProblemError as exc:
            if exc.status == 401:
                self.failed(username, address)
            raise
        self.succeeded(username, address)


def _refusal(what: str, username: str, address: str, limit: RateLimitItem, retry: int) -> str:
    window = f"{limit.multiples} s"
    if what == "pair":
        whom = f"user {username!r} from {address}"
    elif what == "user":
        whom = f"user {username!r} from addresses it never logged in from"
    else:
        whom = f"address {address} (users who logged in from it before are not limited)"
    return f"{limit.amount} failed logins for {whom} in {window}; try again in {retry} s"


def client_address(request: Request) -> str:
    """The peer address (a trusted proxy's X-Forwarded-For is applied before: app.main)."""
    return request.client.host if request.client else "unknown"


def for_app(app: FastAPI) -> LoginLimiter:
    """The app's limiter, made from its settings on first use."""
    limiter: LoginLimiter | None = getattr(app.state, "login_limiter", None)
    if limiter is None:
        settings: Settings = app.state.settings
        storage = storage_from_string(storage_url(settings))
        assert isinstance(storage, Storage)  # a synchronous one: the URLs above are
        limiter = LoginLimiter(
            storage,
            settings.login_max_failures,
            settings.login_max_failures_shared,
            settings.login_window_s,
            settings.login_known_for_s,
        )
        app.state.login_limiter = limiter
    return limiter
