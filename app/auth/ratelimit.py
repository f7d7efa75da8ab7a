"""Login throttling that nobody can turn into a lockout: a growing delay, never a block.

Failed logins (401) are counted under keys; a key with ``free`` failures or more makes the
next attempt under it wait ``first_delay_s`` x 2^(failures - free), at most ``max_delay_s``
(1, 2, 4, ... 30 s by default) after its latest failure: 429 with Retry-After, checked before
the password (a refused attempt costs no hash and is not counted). Once the delay has passed
the next attempt is always heard, so a correct password gets in within ``max_delay_s`` whoever
is guessing; guessing itself is held to one try per ``max_delay_s`` per user (2,880 a day
against a password the policy requires to need 10^8 guesses or more: app.auth.passwords).
The keys of an attempt:

- a **device**, when the browser sends the device cookie this service set at an earlier
  successful login *of this user* (``DEVICE_COOKIE``, HttpOnly, sent to the login route
  only, signed with a key derived from MULTICAL_SECRET_KEY so that nobody can make one): its
  own failures only. A browser the user logged in from before is slowed by no one else's
  failures: not by guessing from their own address (NAT, terminal server, proxy), nor from
  anywhere else. This is the way back in without a captcha;
- otherwise the **user** (any address) and the **address** (any user; ``free_per_address``
  failures free, several people may share it).

The trade-off: a browser that never logged in as the user, while someone guesses that user's
password, waits up to ``max_delay_s`` per attempt and shares those attempts with the guesser
(docs/operations.md). Counts are kept in fixed windows of ``forget_after_s`` (15 min): each
window starts from none. A success clears the count of the keys it was checked under but the
address's (anyone with an account there could clear that).

Storage is the ``limits`` library's (its atomic counters with expiry, in Redis when
configured, so that every API process shares them, else in this process's memory); the times
are this module's own clock (``clock``: the wall clock, a simulated one in tests), since the
delays are counted from failures the storage cannot date itself. ``MULTICAL_LOGIN_LIMIT_URL``
(e.g. ``redis://host:6379/2``), else the Redis of ``MULTICAL_QUEUE_URL`` when that is one, else
``memory://``. The client address is the peer's, or with ``MULTICAL_TRUSTED_PROXIES`` the one a
trusted proxy put in ``X-Forwarded-For`` (app.main installs uvicorn's proxy-headers
middleware for exactly those; ``multical serve`` trusts no proxy by default, not even loopback).
"""

from __future__ import annotations

import hashlib
import hmac
import math
import secrets
from dataclasses import dataclass

from fastapi import FastAPI, Request
from limits.storage import Storage, storage_from_string

from app.clock import Clock, SystemClock
from app.errors import ProblemError
from app.settings import Settings

NAMESPACE = "multical-login"
DEVICE_COOKIE = "multical_device"
DEVICE_COOKIE_PATH = "/api/v1/auth/login"
DEVICE_COOKIE_MAX_AGE_S = 180 * 86400


def storage_url(settings: Settings) -> str:
    if settings.login_limit_url:
        return settings.login_limit_url
    if settings.queue_url.startswith(("redis://", "rediss://", "unix://")):
        return settings.queue_url
    return "memory://"


@dataclass(frozen=True)
class Policy:
    free: int = 3
    free_per_address: int = 15
    first_delay_s: float = 1.0
    max_delay_s: float = 30.0
    forget_after_s: float = 900.0

    def delay_s(self, failures: int, free: int) -> float:
        """How long after the latest of ``failures`` the next attempt waits."""
        if failures < free:
            return 0.0
        return min(self.max_delay_s, self.first_delay_s * 2.0 ** min(failures - free, 64))


@dataclass(frozen=True)
class Key:
    kind: str  # device | user | address
    name: str  # what the 429 says
    free: int
    storage_id: str  # a digest: no username or address is stored in the clear


@dataclass(frozen=True)
class Attempt:
    username: str
    address: str
    device_id: str | None  # a device cookie valid for this username
    keys: tuple[Key, ...]


class LoginThrottle:
    def __init__(
        self,
        storage: Storage,
        policy: Policy,
        device_secret: bytes,
        clock: Clock | None = None,
        namespace: str = NAMESPACE,
    ) -> None:
        self.storage, self.policy, self.namespace = storage, policy, namespace
        self._device_secret = device_secret
        self.clock = clock or SystemClock()
        self._keep_s = max(1, math.ceil(2 * policy.forget_after_s))  # storage expiry

    # --- the device cookie ---------------------------------------------------------------

    def _signature(self, device_id: str, username: str) -> str:
        message = f"{device_id}\n{username.lower()}".encode()
        return hmac.new(self._device_secret, message, hashlib.sha256).hexdigest()[:32]

    def device_cookie(self, username: str, device_id: str | None = None) -> str:
        """A cookie value for this username (a new device unless ``device_id``)."""
        device_id = device_id or secrets.token_urlsafe(12)
        return f"{device_id}.{self._signature(device_id, username)}"

    def device_of(self, cookie: str | None, username: str) -> str | None:
        """The device id of a cookie this service signed for ``username``, else None."""
        device_id, _, signature = (cookie or "").partition(".")
        if not device_id or not signature:
            return None
        expected = self._signature(device_id, username)
        return device_id if hmac.compare_digest(signature.encode(), expected.encode()) else None

    # --- attempts ------------------------------------------------------------------------

    def attempt(self, username: str, address: str, device_cookie: str | None) -> Attempt:
        device_id = self.device_of(device_cookie, username)
        free, per_address = self.policy.free, self.policy.free_per_address
        if device_id is not None:
            keys: tuple[Key, ...] = (
                self._key("device", device_id, f"user {username!r} from this browser", free),
            )
        else:
            keys = (
                self._key("user", username.lower(), f"user {username!r}", free),
                self._key("address", address, f"address {address}", per_address),
            )
        return Attempt(username, address, device_id, keys)

    def check(self, attempt: Attempt) -> None:
        """429 naming the key that waits longest, with Retry-After; nothing counted."""
        now = self._now_s()
        waits = [(self._wait_s(key, now), key) for key in attempt.keys]
        wait, key = max(waits, key=lambda w: w[0])
        if wait <= 0:
            return
        retry = max(1, math.ceil(wait))
        failures = self.storage.get(self._base(key, now) + "/n")
        device = (
            ""
            if key.kind == "device"
            else "; a browser that logged in as this user before is not slowed by others' failures"
        )
        raise ProblemError(
            429,
            f"login attempts for {key.name} are slowed after {failures} failures: try again "
            f"in {retry} s (the delay doubles with each failure, up to "
            f"{self.policy.max_delay_s:g} s){device}",
            field="request" if key.kind == "address" else "body.username",
            headers={"Retry-After": str(retry)},
        )

    def failed(self, attempt: Attempt) -> None:
        now = self._now_s()
        for key in attempt.keys:
            base = self._base(key, now)
            n = self.storage.incr(base + "/n", self._keep_s)
            # one writer per n (the counter is atomic), so this key is written exactly once
            self.storage.incr(f"{base}/at/{n}", self._keep_s, amount=int(now * 1000))
            if n > 1:
                self.storage.clear(f"{base}/at/{n - 1}")

    def succeeded(self, attempt: Attempt) -> str:
        """Clear the user's and the device's counts; the device cookie to set."""
        now = self._now_s()
        for key in attempt.keys:
            if key.kind == "address":
                continue
            base = self._base(key, now)
            n = self.storage.get(base + "/n")
            self.storage.clear(base + "/n")
            self.storage.clear(f"{base}/at/{n}")
        return self.device_cookie(attempt.username, attempt.device_id)

    # --- storage -------------------------------------------------------------------------

    def _now_s(self) -> float:
        return self.clock.now().timestamp()

    @staticmethod
    def _key(kind: str, value: str, name: str, free: int) -> Key:
        digest = hashlib.sha256(f"{kind}\n{value}".encode()).hexdigest()[:32]
        return Key(kind, name, free, digest)

    def _base(self, key: Key, now_s: float) -> str:
        window = math.floor(now_s / self.policy.forget_after_s)
        return f"{self.namespace}/{key.kind}/{key.storage_id}/{window}"

    def _wait_s(self, key: Key, now_s: float) -> float:
        base = self._base(key, now_s)
        n = self.storage.get(base + "/n")
        if n < key.free:
            return 0.0
        at_ms = self.storage.get(f"{base}/at/{n}")
        if at_ms == 0:  # its failure is being recorded this instant
            last_s = now_s
        elif at_ms / 1000 > now_s + 1.0:  # not a time this clock gave: do not hold anyone
            return 0.0
        else:
            last_s = min(at_ms / 1000, now_s)
        return last_s + self.policy.delay_s(n, key.free) - now_s


def client_address(request: Request) -> str:
    """The peer address (a trusted proxy's X-Forwarded-For is applied before: app.main)."""
    return request.client.host if request.client else "unknown"


def device_secret(settings: Settings) -> bytes:
    return hmac.new(settings.secret_key.encode(), b"multical-login-device/1", "sha256").digest()


def policy(settings: Settings) -> Policy:
    return Policy(
        free=settings.login_free_failures,
        free_per_address=settings.login_free_failures_per_address,
        first_delay_s=settings.login_first_delay_s,
        max_delay_s=settings.login_max_delay_s,
        forget_after_s=settings.login_forget_after_s,
    )


def for_app(app: FastAPI) -> LoginThrottle:
    """The app's throttle, made from its settings on first use."""
    throttle: LoginThrottle | None = getattr(app.state, "login_throttle", None)
    if throttle is None:
        settings: Settings = app.state.settings
        storage = storage_from_string(storage_url(settings))
        assert isinstance(storage, Storage)  # a synchronous one: the URLs above are
        throttle = LoginThrottle(storage, policy(settings), device_secret(settings))
        app.state.login_throttle = throttle
    return throttle
