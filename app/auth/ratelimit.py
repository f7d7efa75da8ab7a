"""Login rate limiting: a sliding window of failed logins per username and per client address.

After ``max_failures`` failures within ``window_s`` for the username, or from the address, a
login is answered 429 with ``Retry-After`` (seconds until the oldest failure in the window
expires) before the password is looked at. A successful login clears its username's
failures (not its address's: one valid account must not reset the count for guessing
others). The state is in this process's memory: with several API processes or replicas each
counts on its own, so the effective limit is per replica (put a limit at the proxy too).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from fastapi import FastAPI, Request

from app.errors import ProblemError

_SWEEP_EVERY = 1000  # calls between sweeps of keys whose failures all expired


class LoginLimiter:
    def __init__(
        self,
        max_failures: int = 10,
        window_s: float = 300.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.max_failures, self.window_s, self.clock = max_failures, window_s, clock
        self._failures: dict[tuple[str, str], deque[float]] = {}
        self._lock = threading.Lock()
        self._calls = 0

    def _recent(self, key: tuple[str, str], now: float) -> deque[float]:
        times = self._failures.get(key)
        if times is None:
            return deque()
        while times and times[0] <= now - self.window_s:
            times.popleft()
        if not times:
            del self._failures[key]
        return times

    def _sweep(self, now: float) -> None:
        for key in list(self._failures):
            self._recent(key, now)

    def check(self, username: str, address: str) -> None:
        """429 if the username or the address has used up its failures."""
        with self._lock:
            now = self.clock()
            self._calls += 1
            if self._calls % _SWEEP_EVERY == 0:
                self._sweep(now)
            for key, what in (
                (("user", username.lower()), f"user {username!r}"),
                (("addr", address), f"address {address}"),
            ):
                times = self._recent(key, now)
                if len(times) >= self.max_failures:
                    retry = max(1, math.ceil(times[0] + self.window_s - now))
                    raise ProblemError(
                        429,
                        f"{len(times)} failed logins for {what} in the last "
                        f"{self.window_s:g} s; try again in {retry} s",
                        field="body.username" if key[0] == "user" else "request",
                        headers={"Retry-After": str(retry)},
                    )

    def failed(self, username: str, address: str) -> None:
        with self._lock:
            now = self.clock()
            for key in (("user", username.lower()), ("addr", address)):
                self._failures.setdefault(key, deque()).append(now)

    def succeeded(self, username: str) -> None:
        with self._lock:
            self._failures.pop(("user", username.lower()), None)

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
        self.succeeded(username)


def client_address(request: Request) -> str:
    """The peer address (uvicorn puts X-Forwarded-For there for trusted proxies only)."""
    return request.client.host if request.client else "unknown"


def for_app(app: FastAPI) -> LoginLimiter:
    """The app's limiter, made from its settings on first use."""
    limiter: LoginLimiter | None = getattr(app.state, "login_limiter", None)
    if limiter is None:
        settings = app.state.settings
        limiter = LoginLimiter(settings.login_max_failures, settings.login_window_s)
        app.state.login_limiter = limiter
    return limiter
