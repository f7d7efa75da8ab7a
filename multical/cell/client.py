"""A gateway client over the standard library: the contract of docs/gateway.md, with retries.

Every call is retried with exponential backoff (:class:`RetryPolicy`) on connection errors,
timeouts, 5xx and 429; a 4xx other than 429 is a bug or a revoked token and raises
:class:`GatewayError` at once, with the server's problem+json ``detail`` and ``field``. A
readings post carries an ``Idempotency-Key`` the caller made once per batch (see
:func:`batch_key`); the client sends the same key and body on every retry, so the batch is
stored exactly once whatever happened to the earlier attempts.
"""

from __future__ import annotations

import hashlib
import http.client
import json
import random
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

RETRY_STATUSES = frozenset({429, 500, 502, 503, 504})
"""HTTP statuses worth retrying (the rest of 5xx are retried too, see ``_retryable``)."""


@dataclass(frozen=True)
class RetryPolicy:
    """Exponential backoff: ``first_delay_s``, then times ``factor`` per attempt, each capped at
    ``max_delay_s``; after ``give_up_s`` seconds (wall) since the first attempt the call raises
    :class:`GatewayUnavailable`. ``jitter`` spreads each delay by +-that fraction (many cells
    coming back to a restarted server at once); 0 keeps the schedule exact."""

    first_delay_s: float = 0.5
    factor: float = 2.0
    max_delay_s: float = 60.0
    give_up_s: float = 600.0
    jitter: float = 0.0

    def __post_init__(self) -> None:
        if not (self.first_delay_s > 0 and self.factor >= 1 and self.max_delay_s > 0):
            raise ValueError(
                "retry: first_delay_s and max_delay_s must be > 0 and factor >= 1, got "
                f"{self.first_delay_s}, {self.max_delay_s}, {self.factor}"
            )
        if not (self.give_up_s >= 0 and 0 <= self.jitter < 1):
            raise ValueError(
                f"retry: give_up_s must be >= 0 and jitter in [0, 1), got {self.give_up_s}, "
                f"{self.jitter}"
            )

    def delays(self) -> Iterator[float]:
        """The (unjittered) delays before attempt 2, 3, ... in seconds: 0.5, 1, 2, 4, ... cap."""
        d = self.first_delay_s
        while True:
            yield min(d, self.max_delay_s)
            d *= self.factor

    def schedule(self, n: int) -> list[float]:
        """The first ``n`` delays, s."""
        it = self.delays()
        return [next(it) for _ in range(n)]


class GatewayError(Exception):
    """A 4xx answer (not retried): ``status``, the problem's ``title``, ``detail`` and
    ``field`` (e.g. ``header.Idempotency-Key``, ``body[3].joints_deg``)."""

    def __init__(
        self, method: str, path: str, status: int, title: str, detail: str, field: str | None
    ) -> None:
        where = f" ({field})" if field else ""
        super().__init__(f"{method} {path}: {status} {title}: {detail}{where}")
        self.method, self.path, self.status = method, path, status
        self.title, self.detail, self.field = title, detail, field


class GatewayUnavailable(Exception):
    """No usable answer within the retry policy's ``give_up_s`` (the last error is chained)."""


@dataclass
class ClientStats:
    """Counters since the client was made: HTTP attempts, retries (attempts after the first
    of a call), calls given up, readings posts answered as replays."""

    attempts: int = 0
    retries: int = 0
    given_up: int = 0
    replayed_posts: int = 0
    last_error: str = ""
    errors_by_kind: dict[str, int] = field(default_factory=dict)


def batch_key(job_id: int, target_ids: Sequence[int], prefix: str = "mccell") -> str:
    """A deterministic Idempotency-Key for the batch of ``target_ids`` of ``job_id``.

    Made before the first attempt and reused for every retry; being a function of the job and
    its targets, a gateway that restarted and posts the same batch again sends the same key,
    so the server replays instead of storing the readings twice.
    """
    ids = ",".join(str(int(i)) for i in sorted(target_ids))
    digest = hashlib.sha256(f"{int(job_id)}:{ids}".encode()).hexdigest()[:24]
    return f"{prefix}-{int(job_id)}-{len(target_ids)}-{digest}"


def _retryable(status: int) -> bool:
    return status in RETRY_STATUSES or status >= 500


def _problem(raw: bytes) -> tuple[str, str, str | None]:
    try:
        doc = json.loads(raw.decode("utf-8") or "{}")
    except (UnicodeDecodeError, ValueError):
        return "", raw.decode("utf-8", "replace")[:200], None
    if not isinstance(doc, dict):
        return "", str(doc)[:200], None
    detail = doc.get("detail", "")
    return str(doc.get("title", "")), str(detail), doc.get("field")


class GatewayClient:
    """The calls of the gateway contract for one cell.

    url : the service's base URL (``http://server:8000``); token : the cell's gateway token
    (``mcg_...``); timeout_s : per HTTP attempt (connect and read), s; retry : the backoff;
    sleep : the wait between attempts (``time.sleep``).
    """

    def __init__(
        self,
        url: str,
        token: str,
        timeout_s: float = 10.0,
        retry: RetryPolicy | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not url.startswith(("http://", "https://")):
            raise ValueError(f"url {url!r}: give the service's base URL, e.g. http://server:8000")
        self.url = url.rstrip("/")
        self.timeout_s = timeout_s
        self.retry = retry or RetryPolicy()
        self.stats = ClientStats()
        self._headers = {
            "Authorization": f"Bearer {token}",
            "Accept": "application/json",
            "User-Agent": "multical-cell/1",
        }
        self._sleep = sleep
        self._rng = random.Random()

    # -- the contract ----------------------------------------------------------------------
    def heartbeat(
        self, state: str, detail: str = "", plc_link: str | None = None
    ) -> dict[str, Any]:
        """Report ``idle`` | ``busy`` | ``fault``; answers with the status (stop flag ...).
        ``plc_link``: a bridge's connection to its PLC, ``connected`` | ``unreachable`` (the
        fleet page shows it; None: not a bridge, nothing reported)."""
        body: dict[str, Any] = {"state": state}
        if detail:
            body["detail"] = detail
        if plc_link is not None:
            body["plc_link"] = plc_link
        return self._json("POST", "/api/v1/gateway/heartbeat", body)

    def status(self) -> dict[str, Any]:
        """``{cell_id, stop_flag, alarm_level, robot_state, job_pending, server_time}``."""
        return self._json("GET", "/api/v1/gateway/status")

    def next_job(self) -> dict[str, Any] | None:
        """The job to run (``job_id, kind, position, targets``), or None (204: nothing due)."""
        status, doc = self._call("GET", "/api/v1/gateway/next-job")
        return None if status == 204 else doc

    def post_readings(
        self, job_id: int, readings: list[dict[str, Any]], key: str
    ) -> dict[str, Any]:
        """Post one batch with its Idempotency-Key (the same key and body on every retry).

        Answers ``{job_id, idempotency_key, batch_id, stored, reading_ids, target_ids,
        replayed}``; ``replayed`` is true when an earlier attempt had stored it.
        """
        out = self._json(
            "POST",
            f"/api/v1/gateway/jobs/{int(job_id)}/readings",
            readings,
            {"Idempotency-Key": key},
        )
        if out.get("replayed"):
            self.stats.replayed_posts += 1
        return out

    def complete(self, job_id: int) -> dict[str, Any]:
        """``{job_id, state: "completed", n_readings}``; repeating it is harmless."""
        return self._json("POST", f"/api/v1/gateway/jobs/{int(job_id)}/complete")

    def fail(self, job_id: int, reason: str) -> dict[str, Any]:
        """``{job_id, state: "failed", n_readings}``; ``reason`` is shown to the operator."""
        return self._json("POST", f"/api/v1/gateway/jobs/{int(job_id)}/fail", {"reason": reason})

    # -- transport -------------------------------------------------------------------------
    def _json(
        self,
        method: str,
        path: str,
        body: Any = None,
        headers: dict[str, str] | None = None,
    ) -> dict[str, Any]:
        _, doc = self._call(method, path, body, headers)
        return doc if isinstance(doc, dict) else {}

    def _attempt(
        self, method: str, path: str, data: bytes | None, headers: dict[str, str]
    ) -> tuple[int, bytes, str | None]:
        req = urllib.request.Request(self.url + path, data=data, headers=headers, method=method)
        try:
            with urllib.request.urlopen(req, timeout=self.timeout_s) as resp:
                return int(resp.status), resp.read(), None
        except urllib.error.HTTPError as exc:
            raw = exc.read()
            return int(exc.code), raw, exc.headers.get("Retry-After")

    def _call(
        self,
        method: str,
        path: str,
        body: Any = None,
        headers: dict[str, str] | None = None,
    ) -> tuple[int, Any]:
        hdrs = dict(self._headers)
        data = None
        if body is not None:
            data = json.dumps(body).encode("utf-8")  # made once: every retry sends these bytes
            hdrs["Content-Type"] = "application/json"
        hdrs.update(headers or {})
        start = time.monotonic()
        delays = self.retry.delays()
        attempt = 0
        while True:
            attempt += 1
            self.stats.attempts += 1
            if attempt > 1:
                self.stats.retries += 1
            retry_after: float | None = None
            try:
                status, raw, retry_after_text = self._attempt(method, path, data, hdrs)
            except (urllib.error.URLError, http.client.HTTPException, OSError) as exc:
                reason = getattr(exc, "reason", exc)
                error = f"{type(reason).__name__}: {reason}"
                self._count(type(reason).__name__)
            else:
                if status < 400:
                    if status == 204 or not raw:
                        return status, None
                    return status, json.loads(raw.decode("utf-8"))
                title, detail, fld = _problem(raw)
                if not _retryable(status):
                    raise GatewayError(method, path, status, title, detail, fld)
                error = f"HTTP {status} {title or ''}".strip()
                self._count(str(status))
                if retry_after_text and retry_after_text.strip().isdigit():
                    retry_after = float(retry_after_text)
            self.stats.last_error = error
            delay = next(delays)
            if retry_after is not None:
                delay = min(max(delay, retry_after), self.retry.max_delay_s)
            if self.retry.jitter:
                delay *= 1.0 + self.retry.jitter * self._rng.uniform(-1.0, 1.0)
            elapsed = time.monotonic() - start
            if elapsed + delay > self.retry.give_up_s:
                self.stats.given_up += 1
                raise GatewayUnavailable(
                    f"{method} {path}: no answer after {attempt} attempts in {elapsed:.1f} s "
                    f"(last: {error}); is the service at {self.url} running?"
                )
            self._sleep(delay)

    def _count(self, kind: str) -> None:
        self.stats.errors_by_kind[kind] = self.stats.errors_by_kind.get(kind, 0) + 1
