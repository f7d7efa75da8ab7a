"""The gateway contract for a PLC on OPC UA: ``multical gateway opcua --config cell.toml``.

Two tasks on one event loop, beside the PLC session (:class:`~multical.gateway.plc.PlcLink`):

- **status**: on every robot state change (a subscription) and every ``heartbeat_s``, a
  heartbeat with the PLC's state (``producing`` -> ``busy``, ``idle``, ``fault``); its answer's
  stop flag and alarm level are written to the PLC, with ``LastContact`` and the clock skew
  (the PLC's clock against the service's ``server_time``). While the service does not answer,
  the client retries (:class:`~multical.cell.client.RetryPolicy`) and the PLC keeps the last
  known stop flag, with ``Service.Unreachable`` true until an answer comes.
- **jobs**: while the PLC is ``idle``, ``next-job`` every ``poll_s`` (and on the change to
  idle); a job runs through :class:`~multical.cell.jobs.JobRunner` (the client, the on-disk
  journal and the idempotency keys of :mod:`multical.cell`) in a worker thread, each target
  measured by the move handshake (:class:`OpcuaInstrument`), with ``JobActive`` set on the PLC
  meanwhile. A reading outside the sensors' range, a handshake timeout or a PLC fault fails the
  job with that reason; nothing of it is posted after.

Timestamps: ``measured_at`` is the PLC's ``MeasuredAt``. Within ``clock_tolerance_s`` of the
service's clock it is posted as it is; beyond, it is moved onto the service's clock by the
measured skew and ``Service.ClockSkewExceeded`` is set (docs/gateway.md, "Clocks").
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import threading
import time
from collections.abc import Callable
from typing import Any

from multical.cell.client import GatewayClient, GatewayUnavailable, RetryPolicy
from multical.cell.jobs import (
    CellCounters,
    JobReport,
    JobRunner,
    Reading,
    TargetFailed,
    TargetPath,
)
from multical.cell.journal import BatchJournal
from multical.cell.truth import out_of_range_reason
from multical.gateway.config import BridgeConfig
from multical.gateway.plc import LOST, PlcLink

STATE_TO_HEARTBEAT = {"producing": "busy", "idle": "idle", "fault": "fault"}


class OpcuaInstrument:
    """Measures a job's targets over the PLC's move handshake (the bridge's
    :class:`~multical.cell.jobs.Instrument`); called from the job's worker thread."""

    def __init__(self, bridge: Bridge, loop: asyncio.AbstractEventLoop) -> None:
        self.bridge, self.loop = bridge, loop

    def reading(
        self, target_id: int, joints_deg: Any, position: int, kind: str, path: TargetPath
    ) -> Reading:
        b = self.bridge
        align = kind == "calibration"
        joints = [float(v) for v in joints_deg]
        fut = asyncio.run_coroutine_threadsafe(
            b.plc.move_and_read(target_id, joints, position, align, path), self.loop
        )
        latch = fut.result()
        half = b.config.sensor_half_range_mm
        if any(abs(v) > half for v in latch.displacement_mm):
            raise TargetFailed(
                out_of_range_reason(target_id, latch.displacement_mm, half, position)
            )
        return Reading(
            target_id, latch.joints_deg, latch.displacement_mm, b.service_time(latch.measured_at)
        )


class Bridge:
    """One cell's bridge. ``counters`` as the virtual cell's; ``status`` the service's last
    answer; ``skew_s`` the PLC's clock minus the service's (None until measured)."""

    def __init__(self, config: BridgeConfig, log: Callable[[str], None] | None = None) -> None:
        self.config = config
        self._log = log or (lambda line: None)
        self.counters = CellCounters()
        self.status: dict[str, Any] = {}
        self.skew_s: float | None = None
        self.unreachable = False
        self.client = GatewayClient(
            config.url,
            config.token,
            timeout_s=10.0,
            retry=RetryPolicy(give_up_s=config.give_up_s, jitter=0.1),
            sleep=self._retry_sleep,
        )
        self.journal = BatchJournal(config.journal)
        self.stop_thread = threading.Event()
        self.runner = JobRunner(
            self.client,
            self.journal,
            self.counters,
            batch_size=config.batch_size,
            should_stop=self.stop_thread.is_set,
            log=self._log,
        )
        self._wake = asyncio.Event()
        self.plc = PlcLink(config.plc, config.nodes, config.timing, self._log, self._changed)
        self._loop: asyncio.AbstractEventLoop | None = None

    # -- running ---------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event) -> CellCounters:
        """Until ``stop`` is set: the PLC session, the status and the jobs tasks."""
        self._loop = asyncio.get_running_loop()
        tasks = [
            asyncio.create_task(c)
            for c in (self.plc.run(stop), self._status_loop(stop), self._jobs_loop(stop))
        ]
        stopper = asyncio.create_task(stop.wait())
        try:
            done, _ = await asyncio.wait({*tasks, stopper}, return_when=asyncio.FIRST_COMPLETED)
            for t in done:
                if t is not stopper and t.exception() is not None:
                    raise t.exception()  # type: ignore[misc]
        finally:
            stop.set()
            self.stop_thread.set()
            self._wake.set()
            for t in (*tasks, stopper):
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        return self.counters

    def _changed(self, name: str, value: Any) -> None:
        if name == "robot_state":
            self._wake.set()

    def _retry_sleep(self, seconds: float) -> None:
        """The client's wait between attempts (a worker thread): the service is unreachable."""
        if not self.unreachable and self._loop is not None:
            self.unreachable = True
            self._log("service unreachable; retrying (the PLC keeps the last stop flag)")
            asyncio.run_coroutine_threadsafe(self._publish_unreachable(True), self._loop)
        time.sleep(seconds)

    async def _publish_unreachable(self, value: bool) -> None:
        with contextlib.suppress(*LOST):  # written again with the next status
            await self.plc.write(service_unreachable=value)

    async def _http(self, fn: Callable[..., Any], *args: Any) -> Any:
        out = await asyncio.to_thread(fn, *args)
        if self.unreachable:
            self.unreachable = False
            self._log("service reachable again")
        return out

    def robot_state(self) -> str:
        return str(self.plc.values.get("robot_state") or "idle")

    # -- status ----------------------------------------------------------------------------
    async def _status_loop(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            self._wake.clear()
            try:
                if self.plc.connected.is_set():
                    await self.heartbeat()
                else:
                    await self.heartbeat_plc_lost()
            except GatewayUnavailable as exc:
                self.counters.gave_up += 1
                self._log(f"service unreachable ({exc}); carrying on")
            except LOST:
                pass  # the PLC went away mid-heartbeat: the next one says so
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), self.config.timing.heartbeat_s)

    async def heartbeat_plc_lost(self) -> dict[str, Any]:
        """While the PLC is unreachable: a ``fault`` heartbeat with ``plc_link`` unreachable,
        so the service shows the bridge alive and its PLC gone (no job is offered to a faulted
        cell); nothing is written to the PLC."""
        st: dict[str, Any] = await self._http(
            self.client.heartbeat, "fault", "PLC unreachable", "unreachable"
        )
        return st

    async def heartbeat(self) -> dict[str, Any]:
        """Report the PLC's state, write the answer's stop flag, alarm level, contact time
        and clock skew to the PLC."""
        state = STATE_TO_HEARTBEAT.get(self.robot_state(), "fault")
        detail = ""
        tol = self.config.timing.clock_tolerance_s
        if self.skew_s is not None and abs(self.skew_s) > tol:
            detail = f"PLC clock {self.skew_s:+.1f} s off the service's (tolerance {tol:g} s)"
        t0 = time.time()
        st: dict[str, Any] = await self._http(self.client.heartbeat, state, detail, "connected")
        t1 = time.time()
        plc_now = await self.plc.read_signal("plc_clock")
        t2 = time.time()
        self.status = st
        server = dt.datetime.fromisoformat(str(st["server_time"]))
        # both clocks against this host's, each at the middle of its round trip
        service_off = server.timestamp() - (t0 + t1) / 2
        plc_off = _aware(plc_now).timestamp() - (t1 + t2) / 2
        self.skew_s = plc_off - service_off
        await self.plc.write(
            stop_flag=bool(st.get("stop_flag", False)),
            alarm_level=str(st.get("alarm_level", "ok")),
            service_unreachable=False,
            last_contact=server,
            clock_skew_s=float(self.skew_s),
            clock_skew_exceeded=abs(self.skew_s) > tol,
        )
        self.counters.stop_flag = bool(st.get("stop_flag", False))
        self.counters.alarm_level = str(st.get("alarm_level", "ok"))
        return st

    def service_time(self, plc_time: dt.datetime) -> dt.datetime:
        """A PLC timestamp as posted: as it is within the tolerance, else on the service's
        clock (the measured skew taken off)."""
        t = _aware(plc_time)
        if self.skew_s is None or abs(self.skew_s) <= self.config.timing.clock_tolerance_s:
            return t
        return t - dt.timedelta(seconds=self.skew_s)

    # -- jobs ------------------------------------------------------------------------------
    async def _jobs_loop(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            await self.plc.connected.wait()
            try:
                if self.robot_state() == "idle" and self.status:
                    job = await self._http(self.client.next_job)
                    if job is not None:
                        await self.run_job(job)
                        continue
            except GatewayUnavailable as exc:
                self.counters.gave_up += 1
                self._log(f"service unreachable ({exc}); carrying on")
            except LOST:
                continue
            await _sleep(stop, self.config.timing.poll_s)

    async def run_job(self, job: dict[str, Any]) -> JobReport:
        """Run one offered job on the PLC (JobActive set meanwhile)."""
        assert self._loop is not None
        job_id = int(job["job_id"])
        await self.plc.write(job_active=True, job_id=job_id)
        try:
            rep: JobReport = await asyncio.to_thread(
                self.runner.run, job, OpcuaInstrument(self, self._loop)
            )
        finally:
            with contextlib.suppress(*LOST):
                await self.plc.write(job_active=False, job_id=0)
        self.counters.readings_measured += rep.measured
        self._log(rep.line())
        return rep


def _aware(t: Any) -> dt.datetime:
    if not isinstance(t, dt.datetime):
        raise TypeError(f"expected a DateTime from the PLC, got {t!r}")
    return t if t.tzinfo is not None else t.replace(tzinfo=dt.UTC)


async def _sleep(stop: asyncio.Event, seconds: float) -> None:
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(stop.wait(), seconds)
