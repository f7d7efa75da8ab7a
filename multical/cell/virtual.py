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
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from multical.cell.client import GatewayClient, GatewayError, GatewayUnavailable, batch_key
from multical.cell.journal import BatchJournal, BatchRecord
from multical.cell.physics import Accuracy, CellPhysics, Measured, drift_rates_per_s
from multical.measurement.errors import InputError
from multical.measurement.session import SENSOR_HALF_RANGE_MM
from multical.robots.presets import preset
from multical.robots.rod import Rod
from multical.simulate.session import PAPER_FIXTURE_W_MM, default_T_base_W

Array = NDArray[np.float64]
AlignPolicy = Literal["calibration", "always", "never"]
FIXTURE_W_MM = PAPER_FIXTURE_W_MM
"""The cell's default fixture table: the paper's Table 1 (datums in W, mm)."""


class StopEvent(Protocol):
    def is_set(self) -> bool: ...


@dataclass(frozen=True)
class CellConfig:
    """A virtual cell. Times are simulated seconds unless named ``_wall_``.

    seed : the true errors (when ``errors`` is None) and the noise; robot : preset name;
    errors : (N, 5) true TCP-model errors (mm, rad), None for seeded ``random_errors``, zeros
        for a perfect robot; T_base_W : (4, 4) true device pose; fixture_W_mm : (p, 3) true
        datums (default Table 1); rod : the measuring rod;
    sensor_sd_mm : reading noise; sensor_half_range_mm : readings beyond fail the job;
    time_scale : simulated seconds per wall second; production_s, intermission_s : the cycle;
    target_s : time per target (move, align, read); poll_s : between next-job polls;
    heartbeat_wall_s : between heartbeats, wall seconds;
    drift_mm_per_h / drift_deg_per_h : linear drift of MDH parameters by name (``a2``,
        ``theta2``), mm or deg per simulated hour;
    bump_at_s, bump_mm : from then on every reading is offset by bump_mm (W), the device
        having moved by -bump_mm;
    align : which jobs are aligned on the sensors (module doc); batch_size : readings per post
        (None: one batch per job); state_file : JSON progress after each job; journal_file :
        the batch record (JSON lines) kept across restarts, None: in memory.
    """

    seed: int = 0
    robot: str = "staubli_tx90"
    errors: Array | None = None
    T_base_W: Array = field(default_factory=default_T_base_W)
    fixture_W_mm: Array = field(default_factory=lambda: FIXTURE_W_MM.copy())
    rod: Rod = field(default_factory=lambda: Rod(125.0, 500.0, 90.0))
    sensor_sd_mm: float = 0.003
    sensor_half_range_mm: float = SENSOR_HALF_RANGE_MM
    time_scale: float = 60.0
    production_s: float = 1800.0
    intermission_s: float = 300.0
    target_s: float = 6.0
    poll_s: float = 15.0
    heartbeat_wall_s: float = 5.0
    drift_mm_per_h: dict[str, float] = field(default_factory=dict)
    drift_deg_per_h: dict[str, float] = field(default_factory=dict)
    bump_at_s: float | None = None
    bump_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    align: AlignPolicy = "calibration"
    batch_size: int | None = None
    state_file: str | Path | None = None
    journal_file: str | Path | None = None

    def __post_init__(self) -> None:
        positive = {
            "time_scale": self.time_scale,
            "intermission_s": self.intermission_s,
            "poll_s": self.poll_s,
            "heartbeat_wall_s": self.heartbeat_wall_s,
        }
        for name, v in positive.items():
            if not (np.isfinite(v) and v > 0):
                raise InputError(name, f"is {v}; give a number > 0")
        for name, v in {
            "production_s": self.production_s,
            "target_s": self.target_s,
            "sensor_sd_mm": self.sensor_sd_mm,
        }.items():
            if not (np.isfinite(v) and v >= 0):
                raise InputError(name, f"is {v}; give a number >= 0")
        if self.bump_at_s is not None and not (np.isfinite(self.bump_at_s) and self.bump_at_s >= 0):
            raise InputError("bump_at_s", f"is {self.bump_at_s}; give a simulated time >= 0 s")
        if len(self.bump_mm) != 3 or not np.all(np.isfinite(self.bump_mm)):
            raise InputError("bump_mm", f"is {self.bump_mm}; give 3 finite numbers (W, mm)")
        if self.batch_size is not None and self.batch_size < 1:
            raise InputError("batch_size", f"is {self.batch_size}; give 1 or more")
        if self.align not in ("calibration", "always", "never"):
            raise InputError("align", f"is {self.align!r}; use calibration, always or never")
        if np.asarray(self.fixture_W_mm).ndim != 2 or np.asarray(self.fixture_W_mm).shape[1] != 3:
            raise InputError("fixture_W_mm", "give (p, 3) datums in W, mm")
        try:
            n_joints = preset(self.robot).n_joints
        except KeyError as exc:
            raise InputError("robot", str(exc.args[0])) from None
        drift_rates_per_s(n_joints, self.drift_mm_per_h, self.drift_deg_per_h)  # names, units


@dataclass(frozen=True)
class TruthAt:
    """The truth at simulated time ``t_s``: flange_mdh / tcp_mdh (N, 5) mm / rad, rows : the
    flange model as MDH rows (mm, deg), T_base_W (4, 4), bumped and the reading offset
    bump_mm (W, mm) in effect."""

    t_s: float
    flange_mdh: Array
    tcp_mdh: Array
    rows: list[dict[str, float]]
    T_base_W: Array
    bumped: bool
    bump_mm: Array


@dataclass
class CellCounters:
    """Progress since start (what ``state_file`` holds)."""

    sim_time_s: float = 0.0
    cycles: int = 0
    checks_run: int = 0
    calibration_jobs_run: int = 0
    jobs_completed: int = 0
    jobs_failed: int = 0
    jobs_abandoned: int = 0
    readings_measured: int = 0
    readings_posted: int = 0
    batches_posted: int = 0
    batches_replayed: int = 0
    retries: int = 0
    gave_up: int = 0
    bump_applied: bool = False
    stop_flag: bool = False
    alarm_level: str = "ok"
    last_job: dict[str, Any] | None = None


@dataclass(frozen=True)
class JobReport:
    """One job as run: state ``completed`` | ``failed`` | ``abandoned`` (the server refused
    it, e.g. cancelled: 404/409) | ``interrupted`` (the stop event came mid-job: what was
    measured is posted, the job stays running for the next run); measured / posted / replayed
    readings; reason of a failure; server_n_readings : the server's count after complete or fail."""

    job_id: int
    kind: str
    position: int
    state: str
    measured: int
    posted: int
    replayed: int
    reason: str = ""
    server_n_readings: int | None = None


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
    physics, :meth:`measure_targets`, :meth:`truth_at` and :meth:`accuracy_mm`, work); log : one
    line per job and per event (default: silent); sleep : the wall wait (``time.sleep``);
    now : the time stamped on readings (default: the system clock; the demo's shared clock).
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
        robot = preset(cfg.robot)
        self.physics = CellPhysics(
            robot,
            cfg.rod,
            errors=cfg.errors,
            T_base_W=cfg.T_base_W,
            fixture_W_mm=cfg.fixture_W_mm,
            drift_per_s=drift_rates_per_s(robot.n_joints, cfg.drift_mm_per_h, cfg.drift_deg_per_h),
            bump_at_s=cfg.bump_at_s,
            bump_mm=cfg.bump_mm,
            sensor_sd_mm=cfg.sensor_sd_mm,
            sensor_half_range_mm=cfg.sensor_half_range_mm,
            seed=cfg.seed,
        )
        self.client = client
        self.journal = BatchJournal(cfg.journal_file)
        self.counters = CellCounters()
        self.t_s = 0.0
        self.status: dict[str, Any] = {}
        self._log = log or (lambda line: None)
        self._sleep = sleep
        self._now = now or (lambda: dt.datetime.now(dt.UTC))  # a reading's measured_at
        self._stop: StopEvent | None = None
        self._deadline_s: float | None = None
        self._last_heartbeat_wall = -float("inf")

    # -- the truth -------------------------------------------------------------------------
    def truth_at(self, t_s: float | None = None) -> TruthAt:
        """The true robot and device at simulated time t_s (default: now)."""
        t = self.t_s if t_s is None else float(t_s)
        p = self.physics
        bumped = p.bumped(t)
        return TruthAt(
            t,
            p.truth_flange_mdh(t),
            p.truth_tcp_mdh(t),
            p.truth_rows(t),
            p.T_base_W.copy(),
            bumped,
            p.bump_mm.copy() if bumped else np.zeros(3),
        )

    def accuracy_mm(self, model: Any, t_s: float | None = None) -> Accuracy:
        """RMS / max / mean TCP position error (base frame, mm) of ``model`` against the truth
        at t_s (default: now) over 100 fixed, seeded workspace configurations.

        model : flange MDH rows ``[{theta_deg, d_mm, a_mm, alpha_deg, beta_deg}]`` (a
        parameter version's ``mdh``, or a document holding ``mdh``) or an (N, 5) array, mm/rad.
        """
        return self.physics.accuracy_mm(model, self.t_s if t_s is None else float(t_s))

    def nominal_rows(self) -> list[dict[str, float]]:
        """The preset's nominal flange model as MDH rows (what an uncalibrated service uses)."""
        return self.physics.robot.mdh_rows()

    # -- measuring -------------------------------------------------------------------------
    def aligns(self, kind: str) -> bool:
        """Whether a job of this kind is aligned on the sensors (``config.align``)."""
        a = self.config.align
        return a == "always" or (a == "calibration" and kind == "calibration")

    def measure_target(self, joints_deg: Any, position: int, align: bool) -> Measured:
        """Measure one target now; simulated time then advances by ``target_s``."""
        m = self.physics.measure(joints_deg, position, self.t_s, align)
        self.counters.readings_measured += 1
        if self.physics.bumped(self.t_s):
            self.counters.bump_applied = True
        return m

    def measure_targets(
        self, joints_deg: Any, position: int = 1, align: bool = True
    ) -> list[Measured]:
        """Measure (k, N) targets in turn, advancing simulated time (no server involved)."""
        out = []
        for q in np.atleast_2d(np.asarray(joints_deg, dtype=float)):
            out.append(self.measure_target(q, position, align))
            self.t_s += self.config.target_s
        return out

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
        """Run one offered job: replay unanswered batches, measure the targets without an
        answered reading, post them in batches, then complete (or fail with the reason)."""
        job_id, kind = int(job["job_id"]), str(job["kind"])
        position = int(job.get("position") or 1)
        if kind == "check":
            self.counters.checks_run += 1
        else:
            self.counters.calibration_jobs_run += 1
        posted = replayed = measured = 0
        try:
            for rec in self.journal.pending(job_id):
                n, r = self._send(rec)
                posted, replayed = posted + n, replayed + r
            done = self.journal.posted_targets(job_id)
            todo = [t for t in job["targets"] if int(t["target_id"]) not in done]
            align = self.aligns(kind)
            batch: list[dict[str, Any]] = []
            size = self.config.batch_size or max(len(todo), 1)
            for t in todo:
                if self._stop is not None and self._stop.is_set():
                    break  # asked to stop: post what was measured, leave the job running
                m = self.measure_target(t["joints_deg"], position, align)
                measured += 1
                self._pass(self.config.target_s, "idle")
                if not m.in_range:
                    if batch:
                        n, r = self._post(job_id, batch)
                        posted, replayed = posted + n, replayed + r
                    reason = (
                        f"target {t['target_id']}: the sensors read "
                        f"{np.round(m.open_loop_mm, 3).tolist()} mm, outside "
                        f"+-{self.config.sensor_half_range_mm:g} mm: the ball missed the device "
                        f"at position {position}; check the device's position and the target"
                    )
                    out = self._client().fail(job_id, reason)
                    return self._finish(
                        job_id,
                        kind,
                        position,
                        "failed",
                        measured,
                        posted,
                        replayed,
                        reason,
                        out.get("n_readings"),
                    )
                batch.append(self._reading(int(t["target_id"]), m))
                if len(batch) >= size:
                    n, r = self._post(job_id, batch)
                    posted, replayed, batch = posted + n, replayed + r, []
            if batch:
                n, r = self._post(job_id, batch)
                posted, replayed = posted + n, replayed + r
            if measured < len(todo):
                reason = "stopped before its last targets; the job stays running"
                return self._finish(
                    job_id, kind, position, "interrupted", measured, posted, replayed, reason, None
                )
            out = self._client().complete(job_id)
        except GatewayError as exc:
            if exc.status == 422:  # the service refused a batch: say why on the job, go on
                reason = f"the service refused the readings: {exc.detail} ({exc.field})"
                out = self._client().fail(job_id, reason[:1000])
                return self._finish(job_id, kind, position, "failed", measured, posted,
                                    replayed, reason, out.get("n_readings"))  # fmt: skip
            if exc.status not in (404, 409):
                raise
            return self._finish(
                job_id, kind, position, "abandoned", measured, posted, replayed, exc.detail, None
            )
        return self._finish(
            job_id,
            kind,
            position,
            "completed",
            measured,
            posted,
            replayed,
            "",
            out.get("n_readings"),
        )

    # -- helpers ---------------------------------------------------------------------------
    def _client(self) -> GatewayClient:
        if self.client is None:
            raise RuntimeError("this VirtualCell has no GatewayClient; pass client=...")
        return self.client

    def _reading(self, target_id: int, m: Measured) -> dict[str, Any]:
        return {
            "target_id": target_id,
            "joints_deg": [float(v) for v in m.joints_deg],
            "displacement_mm": [float(v) for v in m.displacement_mm],
            "measured_at": self._now().isoformat(),
        }

    def _post(self, job_id: int, body: list[dict[str, Any]]) -> tuple[int, int]:
        key = batch_key(job_id, [int(r["target_id"]) for r in body])
        return self._send(self.journal.begin(key, job_id, body))

    def _send(self, rec: BatchRecord) -> tuple[int, int]:
        """Post a recorded batch (same key, same body). Returns (stored now, replayed)."""
        try:
            out = self._client().post_readings(rec.job_id, rec.body, rec.key)
        except GatewayError as exc:
            if exc.status == 422 and exc.field == "header.Idempotency-Key":
                # The key is a function of job and targets: an earlier run of this cell stored
                # this batch (other values, taken before it restarted). It is stored; go on.
                self.journal.ack(rec.key, [])
                self._log(f"job {rec.job_id}: batch {rec.key} was stored by an earlier run")
                return 0, len(rec.body)
            raise
        self.journal.ack(rec.key, list(out.get("reading_ids", [])))
        self.counters.batches_posted += 1
        if out.get("replayed"):
            self.counters.batches_replayed += 1
            return 0, int(out.get("stored", 0))
        self.counters.readings_posted += int(out.get("stored", 0))
        return int(out.get("stored", 0)), 0

    def _finish(
        self,
        job_id: int,
        kind: str,
        position: int,
        state: str,
        measured: int,
        posted: int,
        replayed: int,
        reason: str,
        n_server: Any,
    ) -> JobReport:
        rep = JobReport(
            job_id,
            kind,
            position,
            state,
            measured,
            posted,
            replayed,
            reason,
            None if n_server is None else int(n_server),
        )
        if state == "completed":
            self.counters.jobs_completed += 1
        elif state == "failed":
            self.counters.jobs_failed += 1
        elif state == "abandoned":
            self.counters.jobs_abandoned += 1
        self.counters.last_job = asdict(rep)
        extra = f": {reason}" if reason else ""
        server = (
            f", {rep.server_n_readings} on the server" if rep.server_n_readings is not None else ""
        )
        self._log(
            f"t={self.t_s / 3600:7.3f} h  job {job_id} {kind} @{position}: {state}, "
            f"{measured} measured, {posted} posted, {replayed} replayed{server}{extra}"
        )
        self._sync_counters()
        self._write_state()
        return rep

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
