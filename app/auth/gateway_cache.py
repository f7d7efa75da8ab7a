"""Gateway tokens recently found valid, so the gateway's hot path skips their lookup.

A gateway calls every few seconds with the same token; looking it up (and stamping its last
use, a write) on every call was a query and an UPDATE per request. An entry maps the token's
SHA-256 (never the token) to its cell and lives ``ttl_s`` seconds (monotonic); only tokens
found valid are kept (an unknown token is looked up every time, so nobody fills the cache
with guesses), and at most ``max_entries`` of them (then it starts again empty).

Revocation: the process that revokes a token drops every entry at once and again when the
revoking transaction commits, and a lookup that began before a revocation does not store
what it read (the generation count), so in that process the next request is refused. With
Redis configured (``MULTICAL_LOGIN_LIMIT_URL`` or a Redis ``MULTICAL_QUEUE_URL``, as API
replicas have), the commit is also published (:func:`channel`) and every other API process
drops its entries when it hears it (:class:`RevocationListener`), in milliseconds. Without
Redis, or if the message is lost, another process refuses the token once its entry is older
than ``ttl_s`` (``MULTICAL_AUTH_CACHE_TTL_S``, default 30 s; 0 turns the cache off). A
token's ``last_used_at`` is stamped when it is looked up, so it is at most ``ttl_s`` old.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sqlalchemy import event
from sqlalchemy.orm import Session

CHANNEL = "multical:gateway-token-revoked"
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GatewayCaller:
    """A gateway route's caller: the cell of a live gateway token (from the cache or just
    looked up); the route's unit of work loads the cell's row if it needs it."""

    cell_id: int


@dataclass(frozen=True)
class CachedGateway:
    cell_id: int
    token_id: int
    until: float  # on the cache's clock (time.monotonic)


class GatewayPrincipals:
    def __init__(
        self,
        ttl_s: float,
        max_entries: int = 100_000,
        now: Callable[[], float] = time.monotonic,
        redis_url: str = "",
    ) -> None:
        self.ttl_s, self.max_entries, self._now = ttl_s, max_entries, now
        self.redis_url = redis_url  # where revocations are published (empty: nowhere)
        self._entries: dict[str, CachedGateway] = {}
        self._generation = 0
        self._lock = threading.Lock()

    @property
    def generation(self) -> int:
        """Read before a lookup; pass to :meth:`put` after it."""
        return self._generation

    def get(self, digest: str) -> CachedGateway | None:
        entry = self._entries.get(digest)
        if entry is None:
            return None
        if entry.until <= self._now():
            self._entries.pop(digest, None)
            return None
        return entry

    def put(self, digest: str, cell_id: int, token_id: int, generation: int) -> None:
        """Keep a token found valid by a lookup that began at ``generation``; nothing if a
        revocation came in between (the lookup may have read the row before it)."""
        if self.ttl_s <= 0:
            return
        with self._lock:
            if generation != self._generation:
                return
            if len(self._entries) >= self.max_entries:
                self._entries.clear()
            self._entries[digest] = CachedGateway(cell_id, token_id, self._now() + self.ttl_s)

    def forget_all(self) -> None:
        with self._lock:
            self._generation += 1
            self._entries.clear()

    def forget_when_committed(self, db: Session) -> None:
        """A token is being revoked in ``db``'s transaction: forget now, and again once it
        commits (a request may have read the row, not yet revoked, in between)."""
        self.forget_all()
        event.listen(db, "after_commit", lambda _session: self._committed(), once=True)

    def _committed(self) -> None:
        self.forget_all()
        if not self.redis_url:
            return
        try:
            client = _redis(self.redis_url)
            try:
                client.publish(channel(self.redis_url), "1")
            finally:
                client.close()
        except Exception as exc:  # other processes still refuse it within ttl_s
            log.warning("gateway token revocation not published (%s): %s", CHANNEL, exc)

    def __len__(self) -> int:
        return len(self._entries)


def channel(url: str) -> str:
    """:data:`CHANNEL` for the Redis database of ``url``: Redis's pub/sub ignores database
    numbers, so plants (and test runs) sharing one Redis on different databases stay apart."""
    database = url.rsplit("/", 1)[-1] if url.count("/") >= 3 else "0"
    return f"{CHANNEL}:{database or '0'}"


def _redis(url: str) -> Any:
    import redis  # the service's dependency; only processes configured with Redis load it

    return redis.Redis.from_url(url, socket_timeout=5, socket_connect_timeout=5)


class RevocationListener:
    """Drops ``principals``' entries whenever another process publishes a revocation on
    :func:`channel` (a daemon thread; reconnects after a lost connection, dropping the
    entries then too, since a message may have been missed)."""

    def __init__(self, principals: GatewayPrincipals, url: str) -> None:
        self.principals, self.url = principals, url
        self._stop = threading.Event()
        self.subscribed = threading.Event()  # set once listening (tests wait on it)
        self._thread = threading.Thread(target=self._run, name="gateway-revocations", daemon=True)

    def start(self) -> RevocationListener:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                client = _redis(self.url)
                pubsub = client.pubsub(ignore_subscribe_messages=True)
                pubsub.subscribe(channel(self.url))
                self.principals.forget_all()  # anything missed while not listening
                self.subscribed.set()
                while not self._stop.is_set():
                    if pubsub.get_message(timeout=1.0) is not None:
                        self.principals.forget_all()
                pubsub.close()
                client.close()
            except Exception as exc:
                self.subscribed.clear()
                log.warning("gateway token revocations: %s; retrying in 5 s", exc)
                self._stop.wait(5.0)
