"""The bridge's OPC UA session with the PLC: security, subscriptions, the move handshake.

:class:`PlcLink` keeps one session open (:meth:`PlcLink.run`: connect, subscribe, and after a
lost connection connect again, every ``reconnect_s``). The PLC's signals that change on their
own (robot state, ``InPosition``, the move fault) arrive by subscription (data change
notifications, ``publish_ms``), never by polling; the readings are read in one Read call after
``InPosition``, so they are the values the PLC latched together.

The handshake of one target (:meth:`PlcLink.move_and_read`), docs/integration-opcua.md:

1. reset (on a new session, or after a handshake that did not end): ``Request`` and
   ``Done`` false; wait until ``InPosition`` is false;
2. write ``TargetId``, ``TargetJoints_deg``, ``Position``, ``Align``; then ``Request`` true;
3. wait for ``InPosition`` true with ``ReachedTargetId`` = ``TargetId`` (``move_timeout_s``),
   or a ``Fault`` text: read the axes, the displacements and ``MeasuredAt``;
4. ``Done`` true, ``Request`` false; wait for ``InPosition`` false (``handshake_timeout_s``);
   ``Done`` false.

A connection lost mid-handshake repeats that target's handshake once the PLC is back (nothing
of it was posted); a PLC away longer than ``plc_lost_timeout_s`` fails the target.

Before each session the endpoint is checked (:func:`~multical.gateway.endpoint.preflight`:
the policy offered, the pinned certificate) and no credential is sent to a server that fails
it; a session refused for a reason a setting fixes is one line naming it (``refusal``, logged
once per change and kept for the health file), and is tried again every ``reconnect_s``.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

from asyncua import Client, Node, ua
from asyncua.crypto import security_policies

from multical.cell.jobs import NO_PATH, TargetFailed, TargetPath
from multical.gateway import values
from multical.gateway.config import PlcConfig, Timing
from multical.gateway.endpoint import (
    Refused,
    no_namespace_line,
    preflight,
    refusal,
    unknown_nodes_line,
    wanted,
)
from multical.gateway.nodes import NodeMap, signal_types

LOST = (ConnectionError, OSError, asyncio.TimeoutError, ua.UaError)
"""What a lost or broken session raises (a timeout of a request included)."""


@dataclass(frozen=True)
class Latch:
    """What the PLC latched for one target: joints_deg (as reached), displacement_mm (3),
    measured_at (the PLC's clock)."""

    target_id: int
    joints_deg: list[float]
    displacement_mm: list[float]
    measured_at: dt.datetime


class _StagedClient(Client):
    """asyncua's client, knowing which step of opening a session it is at (``stage``), so a
    failure can be told apart: no secure channel, session refused, user refused."""

    stage = "connect"

    async def open_secure_channel(self, renew: bool = False) -> None:
        if not renew:
            self.stage = "secure channel"
        await super().open_secure_channel(renew)

    async def create_session(self) -> ua.CreateSessionResult:
        self.stage = "create session"
        return await super().create_session()

    async def activate_session(
        self, username: str | None = None, password: str | None = None, certificate: Any = None
    ) -> ua.ActivateSessionResult:
        self.stage = "activate session"
        return await super().activate_session(username, password, certificate)


class _Handler:
    def __init__(self, link: PlcLink) -> None:
        self.link = link

    async def datachange_notification(self, node: Node, val: Any, data: Any) -> None:
        await self.link._changed(node.nodeid, val)

    async def status_change_notification(self, status: Any) -> None:
        self.link._lose(f"subscription status {status}")


class PlcLink:
    """One PLC session. ``connected`` is set while the session is up; ``values`` are the
    subscribed signals' latest values by NodeMap name; ``on_change(name, value)`` is called
    for each notification (the bridge wakes on robot state changes) and with ``link`` when the
    session comes up or goes down; ``refusal`` is the line of a refused session (None once
    connected), ``last_error`` the last reason the session went down or did not come up."""

    SUBSCRIBED = ("robot_state", "in_position", "move_fault")

    def __init__(
        self,
        plc: PlcConfig,
        nodes: NodeMap,
        timing: Timing,
        log: Callable[[str], None] = lambda line: None,
        on_change: Callable[[str, Any], None] = lambda name, value: None,
    ) -> None:
        self.plc, self.nodes, self.timing = plc, nodes, timing
        self._log, self._on_change = log, on_change
        self.connected = asyncio.Event()
        self.values: dict[str, Any] = {}
        self.connects = 0
        self._clean_on = -1
        self._cond = asyncio.Condition()
        self._lost = asyncio.Event()
        self._client: Client | None = None
        self._ns = 0
        self._names: dict[ua.NodeId, str] = {}
        self._types = signal_types(nodes)
        self.refusal: str | None = None
        self.last_error = ""
        self._logged = ""

    # -- the session -----------------------------------------------------------------------
    async def run(self, stop: asyncio.Event) -> None:
        """Keep a session up until ``stop`` is set."""
        while not stop.is_set():
            try:
                await self._session(stop)
            except Refused as exc:
                self.refusal = exc.line
                self._down(f"{exc.line}; trying again every {self.timing.reconnect_s:g} s")
            except LOST as exc:
                self._down(
                    f"PLC {self.plc.endpoint}: {type(exc).__name__}: {exc}; reconnecting every "
                    f"{self.timing.reconnect_s:g} s"
                )
            finally:
                was = self.connected.is_set()
                self.connected.clear()
                await self._close()
                if was:
                    self._on_change("link", False)
            if not stop.is_set():
                await _wait(stop, self.timing.reconnect_s)

    def _down(self, line: str) -> None:
        """Log why the session is down, once per change of reason (a refused session is
        tried again every reconnect_s; the same line each time says nothing new)."""
        self.last_error = line
        if line != self._logged:
            self._log(line)
            self._logged = line
        self._on_change("link", False)

    async def _session(self, stop: asyncio.Event) -> None:
        # who the server is, before any credential goes to it
        server_der = await preflight(self.plc, self.timing.handshake_timeout_s)
        client = _StagedClient(
            self.plc.endpoint,
            timeout=self.timing.handshake_timeout_s,
            watchdog_intervall=self.timing.watchdog_s,
        )
        client.application_uri = self.plc.application_uri
        client.session_timeout = 600_000  # ms; what servers commonly grant (asyncua's 1 h is cut)
        client.name = client.description = "MultiCal OPC UA gateway"
        await self._secure(client, server_der)
        self._lost.clear()

        async def lost(exc: Exception) -> None:
            self._lose(f"{type(exc).__name__}: {exc}")

        client.connection_lost_callback = lost
        try:
            await client.connect()
        except Exception as exc:
            line = refusal(exc, client.stage, self.plc)
            if line is not None:
                raise Refused(line) from exc
            raise
        self._client = client
        namespaces = [str(u) for u in await client.get_namespace_array()]
        if self.plc.namespace_uri not in namespaces:
            raise Refused(no_namespace_line(self.plc, namespaces))
        self._ns = namespaces.index(self.plc.namespace_uri)
        await self._check_nodes(client)
        params = ua.CreateSubscriptionParameters()
        params.RequestedPublishingInterval = self.timing.publish_ms
        params.RequestedLifetimeCount = 3000  # >= 3 keep-alives, as Part 4 asks
        params.RequestedMaxKeepAliveCount = max(1, int(10_000 / self.timing.publish_ms))  # ~10 s
        params.MaxNotificationsPerPublish = 10_000
        params.PublishingEnabled = True
        sub = await client.create_subscription(params, _Handler(self))
        nodes = [client.get_node(self._id(n)) for n in self.SUBSCRIBED]
        self._names = {node.nodeid: name for node, name in zip(nodes, self.SUBSCRIBED, strict=True)}
        await sub.subscribe_data_change(nodes)
        self.connects += 1
        self.refusal = None
        self.last_error = self._logged = ""
        self.connected.set()
        self._log(f"PLC {self.plc.endpoint}: connected ({self.plc.security})")
        self._on_change("link", True)
        stopper = asyncio.create_task(stop.wait())
        loser = asyncio.create_task(self._lost.wait())
        await asyncio.wait({stopper, loser}, return_when=asyncio.FIRST_COMPLETED)
        stopper.cancel()
        loser.cancel()
        if self._lost.is_set():
            raise ConnectionError(self._lost_reason)

    async def _secure(self, client: Client, server_der: bytes | None) -> None:
        """The user and, unless security None, the policy with the server certificate the
        preflight checked (the pin; with the waiver, the one offered)."""
        p = self.plc
        if p.user is not None:
            client.set_user(p.user)
            client.set_password(p.password or "")
        if p.security == "None":
            return
        assert p.certificate is not None and p.private_key is not None  # checked by the config
        assert server_der is not None  # the preflight returns it for a secured policy
        await client.set_security(
            security_policies.SecurityPolicyBasic256Sha256,
            str(p.certificate),
            str(p.private_key),
            server_certificate=server_der,
            mode=wanted(p.security)[1],
        )

    async def _check_nodes(self, client: Client) -> None:
        """Every node of the map exists on the PLC (one Read); else one line naming them."""
        names = [f.name for f in fields(NodeMap)]
        keys: list[tuple[str, str]] = []
        for name in names:
            value = getattr(self.nodes, name)
            for path in value if isinstance(value, tuple) else (value,):
                keys.append((name, path))
        ids = [self.nodes.node_id(path, self._ns) for _, path in keys]
        results = await client.read_attributes([client.get_node(i) for i in ids])
        missing = [
            (name, i.to_string())
            for (name, _), i, dv in zip(keys, ids, results, strict=True)
            if dv.StatusCode is not None and dv.StatusCode.name == "BadNodeIdUnknown"
        ]
        if missing:
            raise Refused(unknown_nodes_line(self.plc, missing))

    async def _close(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(client.disconnect(), self.timing.handshake_timeout_s)

    def _lose(self, reason: str) -> None:
        self._lost_reason = reason
        self._lost.set()
        self.connected.clear()

    async def _changed(self, nodeid: ua.NodeId, value: Any) -> None:
        name = self._names.get(nodeid)
        if name is None:
            return
        self.values[name] = value
        self._on_change(name, value)
        async with self._cond:
            self._cond.notify_all()

    # -- reading and writing ---------------------------------------------------------------
    def _id(self, name: str) -> ua.NodeId:
        return self.nodes.node_id(getattr(self.nodes, name), self._ns)

    def _live(self) -> Client:
        if self._client is None or not self.connected.is_set():
            raise ConnectionError("not connected to the PLC")
        return self._client

    async def write(self, **signals: Any) -> None:
        """Write signals by NodeMap name in one Write call (``stop_flag=True, ...``)."""
        client = self._live()
        nodes, values = [], []
        for name, value in signals.items():
            path = getattr(self.nodes, name)
            nodes.append(client.get_node(self.nodes.node_id(path, self._ns)))
            values.append(ua.Variant(value, self._types[path][0]))
        await client.write_values(nodes, values)

    async def read(self, *paths: str) -> list[Any]:
        """Read node paths (or NodeIds) in one Read call."""
        client = self._live()
        return await client.read_values(
            [client.get_node(self.nodes.node_id(p, self._ns)) for p in paths]
        )

    async def read_signal(self, name: str) -> Any:
        return (await self.read(getattr(self.nodes, name)))[0]

    async def _until(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        """Wait for pred() over the subscribed values; False on timeout; a lost session
        raises ConnectionError."""

        async def wait() -> None:
            async with self._cond:
                while not pred():
                    if not self.connected.is_set():
                        raise ConnectionError("the PLC session was lost")
                    await self._cond.wait()

        waiter = asyncio.create_task(wait())
        lost = asyncio.create_task(self._lost.wait())
        done, _ = await asyncio.wait(
            {waiter, lost}, timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED
        )
        for t in (waiter, lost):
            t.cancel()
        if waiter in done and not waiter.cancelled() and waiter.exception() is None:
            return True
        if lost in done or (waiter in done and waiter.exception() is not None):
            raise ConnectionError("the PLC session was lost")
        return False

    def _latch(self, target_id: int, got: list[Any]) -> Latch:
        """The axes, displacements and MeasuredAt as read, each checked (BadValue)."""
        n, k = self.nodes, len(self.nodes.actual_position)
        joints = [
            values.number(v, node, "actual_position")
            for v, node in zip(got[:k], n.actual_position, strict=True)
        ]
        disp = [
            values.number(v, node, "displacement")
            for v, node in zip(got[k : k + 3], n.displacement, strict=True)
        ]
        return Latch(
            target_id, joints, disp, values.datetime(got[k + 3], n.measured_at, "measured_at")
        )

    # -- the handshake ---------------------------------------------------------------------
    async def move_and_read(
        self,
        target_id: int,
        joints_deg: list[float],
        position: int,
        align: bool,
        path: TargetPath = NO_PATH,
    ) -> Latch:
        """Move to one target and read it (module doc); repeats the handshake after a lost
        session, raises :class:`TargetFailed` on a timeout, a PLC fault or a PLC away for
        longer than ``plc_lost_timeout_s``."""
        while True:
            try:
                await asyncio.wait_for(self.connected.wait(), self.timing.plc_lost_timeout_s)
            except TimeoutError:
                raise TargetFailed(
                    f"target {target_id}: the PLC at {self.plc.endpoint} was unreachable for "
                    f"{self.timing.plc_lost_timeout_s:g} s (timing.plc_lost_timeout_s)"
                ) from None
            try:
                return await self._handshake(target_id, joints_deg, position, align, path)
            except LOST as exc:
                self._log(f"target {target_id}: PLC session lost mid-handshake ({exc}); again")
                self._lose(str(exc))
                await asyncio.sleep(0)

    async def reset(self) -> None:
        """Withdraw any request (a restarted bridge, a reconnected PLC) and wait for the PLC
        to drop InPosition."""
        await self.write(request=False, done=False)
        idle = lambda: not self.values.get("in_position") and not self.values.get("move_fault")  # noqa: E731
        if not await self._until(idle, self.timing.handshake_timeout_s):
            raise TargetFailed(
                "handshake timeout: the PLC kept InPosition (or its Fault) after Request was "
                "withdrawn for "
                f"{self.timing.handshake_timeout_s:g} s (timing.handshake_timeout_s)"
            )

    async def _handshake(
        self, target_id: int, joints_deg: list[float], position: int, align: bool, path: TargetPath
    ) -> Latch:
        t, n = self.timing, self.nodes
        if self._clean_on != self.connects or self.values.get("in_position"):
            await self.reset()  # a new session, or a handshake that did not end: start clean
        self._clean_on = -1
        await self.write(
            target_id=int(target_id),
            target_joints_deg=[float(v) for v in joints_deg],
            via_joints_deg=[float(v) for q in path.via_deg for v in q],
            approach_joints_deg=[float(v) for v in path.approach_deg or ()],
            from_home=bool(path.from_home),
            position=int(position),
            align=bool(align),
        )
        await self.write(request=True)
        paths = (*n.actual_position, *n.displacement, n.measured_at, n.reached_target_id)
        deadline = asyncio.get_running_loop().time() + t.move_timeout_s
        while True:
            left = deadline - asyncio.get_running_loop().time()
            reached = left > 0 and await self._until(
                lambda: bool(self.values.get("in_position") or self.values.get("move_fault")),
                left,
            )
            if not reached:
                await self.write(request=False)
                raise TargetFailed(
                    f"target {target_id}: handshake timeout: the PLC did not report InPosition "
                    f"within {t.move_timeout_s:g} s (timing.move_timeout_s)"
                )
            if self.values.get("move_fault"):
                await self.write(request=False)
                raise TargetFailed(
                    f"target {target_id}: the PLC reports: {self.values['move_fault']}"
                )
            got = await self.read(*paths)
            try:
                echo = values.integer(got[-1], n.reached_target_id, "reached_target_id")
                if echo == int(target_id):
                    latch = self._latch(int(target_id), got[:-1])
                    break
            except values.BadValue as exc:  # the PLC's data, not the bridge, fails the target
                await self.write(request=False, done=False)
                raise TargetFailed(f"target {target_id}: bad data from the PLC: {exc}") from None
            await asyncio.sleep(t.publish_ms / 1000.0)  # InPosition of an older target: wait
        await self.write(done=True, request=False)
        if not await self._until(lambda: not self.values.get("in_position"), t.handshake_timeout_s):
            raise TargetFailed(
                f"target {target_id}: handshake timeout: InPosition not cleared "
                f"{t.handshake_timeout_s:g} s after Done (timing.handshake_timeout_s)"
            )
        await self.write(done=False)
        self._clean_on = self.connects  # ended cleanly on this session: no reset next time
        return latch


async def _wait(stop: asyncio.Event, seconds: float) -> None:
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(stop.wait(), seconds)
