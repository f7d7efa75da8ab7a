"""The virtual cell: a simulated robot cell that speaks the gateway contract.

The loop of a cell's PLC gateway (docs/gateway.md, "Reference client"), on simulated time:

1. **Production** (``production_s``): heartbeat ``busy`` every few wall seconds; the service
   hands out no work. A set stop flag (read from every heartbeat's answer) ends it.
2. **Intermission** (``intermission_s``): heartbeat ``idle``, poll ``next-job``. For a job the
   device is at the job's ``position`` (an operator put it there); for each target the true
   robot is commanded to the target's joints, aligned on the sensors when the job asks for it
   (``align``), and the three sensors are read. Readings go out in batches (one per job, or
   ``batch_size``), each recorded in the :class:`~multical.cell.journal.BatchJournal` under a
   deterministic Idempotency-Key before its first post; then ``complete``. A reading outside
   the sensors' range fails the job with the reason.
3. Repeat. **A stopped cell** (stop flag set by an alarm or an operator) does not produce: its
   cycles are intermissions only, heartbeating ``idle``, and it still runs MultiCal jobs, so
   the recalibration an alarm asks for can be done while the cell stands still.

Alignment: by default calibration jobs are aligned (the paper's procedure; the joints recorded
are the ones reached) and checks are not: a check repeats the same stored joints and compares
the readings with its baseline, so drift and a bumped device show in the readings themselves
(``align="always"`` aligns checks too; the service's check maths then sees them through the
joints reached, with the calibrated model).
"""

from __future__ import annotations

import datetime as dt
import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

from multical.cell.client import GatewayClient, GatewayUnavailable
from multical.cell.config import FIXTURE_W_MM, AlignPolicy, CellConfig
from multical.cell.jobs import CellCounters, JobReport, JobRunner
from multical.cell.journal import BatchJournal
from multical.cell.physics import Accuracy, Measured
from multical.cell.truth import SimulatedCell, TruthAt

__all__ = [
    "FIXTURE_W_MM",
    "AlignPolicy",
    "CellConfig",
    "CellCounters",
    "CycleReport",
    "JobReport",
    "TruthAt",
    "VirtualCell",
]


class StopEvent(Protocol):
    def is_set(self) -> bool: ...


@dataclass(frozen=True)
class CycleReport:
    """One :meth:`VirtualCell.step`: produced (False when stopped), the jobs run, t_s at end."""

    t_s: float
    produced: bool
    jobs: list[JobReport]
    stop_flag: bool


class VirtualCell:
    """A simulated cell speaking the gateway contract through ``client``.

    config : the cell; client : a :class:`~multical.cell.client.GatewayClient` (None: only the
    truth, :meth:`measure_targets`, :meth:`truth_at` and :meth:`accuracy_mm`, work); log : one
    line per job and per event (default: silent); sleep : the wall wait (``time.sleep``);
    now : the time stamped on readings (default: the system clock; the demo's shared clock).
    The truth and the simulated clock are :attr:`sim` (a
    :class:`~multical.cell.truth.SimulatedCell`); the jobs run through a
    :class:`~multical.cell.jobs.JobRunner`.
    """

    def __init__(
        self,
        config: CellConfig | None = None,
        client: GatewayClient | None = None,
        log: Callable[[str], None] | None = None,
        sleep: Callable[[float], None] = time.sleep,
        now: Callable[[], dt.datetime] | None = None,
    ) -> None:
        self.config = cfg = config or CellConfig()
        self.sim = SimulatedCell(cfg, now)
        self.physics = self.sim.physics
        self.client = client
        self.journal = BatchJournal(cfg.journal_file)
        self.counters = CellCounters()
        self.status: dict[str, Any] = {}
        self._log = log or (lambda line: None)
        self._sleep = sleep
        self._stop: StopEvent | None = None
        self._deadline_s: float | None = None
        self._last_heartbeat_wall = -float("inf")
        self._runner: JobRunner | None = None

    # -- the truth (SimulatedCell) ---------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Simulated time now, s."""
        return self.sim.t_s

    @t_s.setter
    def t_s(self, value: float) -> None:
        self.sim.t_s = float(value)

    def truth_at(self, t_s: float | None = None) -> TruthAt:
        """The true robot and device at simulated time t_s (default: now)."""
        return self.sim.truth_at(t_s)

    def accuracy_mm(self, model: Any, t_s: float | None = None) -> Accuracy:
        """TCP error of ``model`` against the truth at t_s (:meth:`SimulatedCell.accuracy_mm`)."""
        return self.sim.accuracy_mm(model, t_s)

    def nominal_rows(self) -> list[dict[str, float]]:
        """The preset's nominal flange model as MDH rows (what an uncalibrated service uses)."""
        return self.sim.nominal_rows()

    def aligns(self, kind: str) -> bool:
        """Whether a job of this kind is aligned on the sensors (``config.align``)."""
        return self.config.aligns(kind)

    def measure_target(self, joints_deg: Any, position: int, align: bool) -> Measured:
        """Measure one target now (simulated time does not advance)."""
        return self.sim.measure_target(joints_deg, position, align)

    def measure_targets(
        self, joints_deg: Any, position: int = 1, align: bool = True
    ) -> list[Measured]:
        """Measure (k, N) targets in turn, advancing simulated time (no server involved)."""
        return self.sim.measure_targets(joints_deg, position, align)

    # -- the loop --------------------------------------------------------------------------
    def run(
        self, duration_s: float | None = None, stop_event: StopEvent | None = None
    ) -> CellCounters:
        """Run cycles until ``duration_s`` simulated seconds have passed or ``stop_event`` is
        set. A server that stays unreachable past the retry policy is logged and the cell
        goes on; a 4xx outside a job (401 revoked token, 403) raises :class:`GatewayError`."""
        self._stop = stop_event
        self._deadline_s = None if duration_s is None else self.t_s + float(duration_s)
        try:
            while not self._should_stop():
                try:
                    self.step()
                except GatewayUnavailable as exc:
                    self.counters.gave_up += 1
                    self._log(f"server unreachable ({exc}); carrying on")
                    self._pass(self.config.poll_s, None)
        finally:
            self._stop, self._deadline_s = None, None
            self._write_state()
        return self.counters

    def step(self) -> CycleReport:
        """One cycle: production (skipped while the stop flag is set), then an intermission
        in which every job offered is run."""
        cfg = self.config
        produced = False
        if not self.status:
            self.status = self._client().status()  # a stopped cell never reports busy
        if not self.status.get("stop_flag", False):
            self._heartbeat("busy", force=True)
            if not self.status.get("stop_flag", False) and cfg.production_s > 0:
                produced = True
                self._pass(cfg.production_s, "busy", end_on_stop_flag=True)
        self._heartbeat("idle", force=True)
        jobs: list[JobReport] = []
        end = self.t_s + cfg.intermission_s
        while self.t_s < end and not self._should_stop():
            job = self._client().next_job()
            if job is not None:
                jobs.append(self.run_job(job))
                if jobs[-1].state != "completed":  # refused or failed: never hammer the server
                    self._pass(cfg.poll_s, "idle")
                continue
            if not self._pass(min(cfg.poll_s, end - self.t_s), "idle"):
                break
        self.counters.cycles += 1
        self._sync_counters()
        return CycleReport(self.t_s, produced, jobs, bool(self.status.get("stop_flag", False)))

    def run_job(self, job: dict[str, Any]) -> JobReport:
        """Run one offered job (:meth:`JobRunner.run`), letting ``target_s`` pass per target,
        then log it and write the state file."""
        rep = self.runner().run(job, self.sim)
        self._log(f"t={self.t_s / 3600:7.3f} h  {rep.line()}")
        self._sync_counters()
        self._write_state()
        return rep

    def runner(self) -> JobRunner:
        """The :class:`JobRunner` of this cell (its client, journal and counters)."""
        if self._runner is None:
            self._runner = JobRunner(
                self._client(),
                self.journal,
                self.counters,
                batch_size=self.config.batch_size,
                should_stop=lambda: self._stop is not None and self._stop.is_set(),
                after_target=self._target_done,
                log=self._log,
            )
        return self._runner

    # -- helpers ---------------------------------------------------------------------------
    def _target_done(self) -> None:
        self._pass(self.config.target_s, "idle")  # moving, aligning and reading take time

    def _client(self) -> GatewayClient:
        if self.client is None:
            raise RuntimeError("this VirtualCell has no GatewayClient; pass client=...")
        return self.client

    def _heartbeat(self, state: str, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_heartbeat_wall < self.config.heartbeat_wall_s:
            return
        st = self._client().heartbeat(state)
        self._last_heartbeat_wall = now
        was = bool(self.status.get("stop_flag", False))
        self.status = st
        if bool(st.get("stop_flag", False)) != was:
            self._log(
                f"t={self.t_s / 3600:7.3f} h  stop flag {'set' if not was else 'cleared'}"
                f" (alarm level {st.get('alarm_level')})"
            )

    def _should_stop(self) -> bool:
        if self._stop is not None and self._stop.is_set():
            return True
        return self._deadline_s is not None and self.t_s >= self._deadline_s

    def _pass(self, sim_s: float, state: str | None, end_on_stop_flag: bool = False) -> bool:
        """Let sim_s simulated seconds pass (wall: sim_s / time_scale), heartbeating ``state``
        every heartbeat_wall_s. False when interrupted (stop event, deadline, stop flag)."""
        cfg = self.config
        remaining = float(sim_s)
        chunk = cfg.heartbeat_wall_s * cfg.time_scale
        while remaining > 1e-12:
            if self._should_stop():
                return False
            step = min(remaining, chunk)
            self._sleep(step / cfg.time_scale)
            self.t_s += step
            remaining -= step
            if state is not None:
                self._heartbeat(state)
                if end_on_stop_flag and self.status.get("stop_flag", False):
                    return False
        return True

    def _sync_counters(self) -> None:
        c = self.counters
        c.sim_time_s = self.t_s
        c.readings_measured = self.sim.readings_measured
        c.moves_checked, c.moves_refused = self.sim.moves_checked, self.sim.moves_refused
        c.moves_unchecked = self.sim.unchecked_moves
        c.bump_applied = c.bump_applied or self.sim.bump_applied
        c.retries = self.client.stats.retries if self.client is not None else 0
        c.stop_flag = bool(self.status.get("stop_flag", False))
        c.alarm_level = str(self.status.get("alarm_level", "ok"))

    def _write_state(self) -> None:
        path = self.config.state_file
        if path is None:
            return
        self._sync_counters()
        doc = {
            "format": "multical.cell-state/1",
            **asdict(self.counters),
            "updated_at": dt.datetime.now(dt.UTC).isoformat(),
        }
        tmp = Path(f"{path}.tmp")
        tmp.write_text(json.dumps(doc, indent=1))
        os.replace(tmp, path)
