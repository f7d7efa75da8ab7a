"""Running one job of the gateway contract, whatever measures its targets.

:class:`JobRunner` is the part of a gateway that is the same for every cell: replay the
journal's unanswered batches of the job, measure each target without an answered reading
(an :class:`Instrument`: the simulator, or a PLC over OPC UA), post the readings in batches
under deterministic Idempotency-Keys recorded in the :class:`~multical.cell.journal.BatchJournal`
before their first attempt, then complete. A target that cannot be measured
(:class:`TargetFailed`: out of the sensors' range, a handshake timeout) fails the job with the
reason, and the readings not posted yet are dropped: nothing of a failed job is posted after
its failure. A 404/409 abandons the job (cancelled or finished elsewhere); a 422 on a batch
fails it with the service's reason.

With ``post_in_background`` the batches are posted by a sender thread, in order, while the
next targets are measured: a service that does not answer holds up the posts (they wait in the
journal, retried under their keys) but not the job, which measures to its last target; it
completes once every batch is answered. A failure waits for the batches recorded before it.
"""

from __future__ import annotations

import datetime as dt
import queue
import threading
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any, Protocol

from multical.cell.client import GatewayClient, GatewayError, batch_key
from multical.cell.journal import BatchJournal, BatchRecord


@dataclass(frozen=True)
class Reading:
    """One target as measured: joints_deg as reached, the three sensors' displacement_mm
    (W), measured_at (aware UTC, the cell's clock)."""

    target_id: int
    joints_deg: list[float]
    displacement_mm: list[float]
    measured_at: dt.datetime

    def body(self) -> dict[str, Any]:
        """The reading as the gateway contract posts it."""
        return {
            "target_id": int(self.target_id),
            "joints_deg": [float(v) for v in self.joints_deg],
            "displacement_mm": [float(v) for v in self.displacement_mm],
            "measured_at": self.measured_at.isoformat(),
        }


class TargetFailed(Exception):
    """A target that cannot be measured; ``reason`` fails the job (shown to the operator)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class TargetPath:
    """How the robot reaches a target: the gateway contract's path fields (docs/gateway.md,
    "Moving to a target"; :mod:`multical.planning.routing`), joints in deg.

    via_deg : the joint waypoints from the previous target's approach point (from home for
    the first target of a job) to this one's; approach_deg : the retreat point on the rod's
    end axis the target is approached from linearly (None: the offer gave none, the robot
    moves to ``joints_deg`` directly); from_home : the first target measured in this run of
    the job (the robot starts a job at home).
    """

    via_deg: tuple[tuple[float, ...], ...] = ()
    approach_deg: tuple[float, ...] | None = None
    from_home: bool = False

    @classmethod
    def of(cls, target: Mapping[str, Any], from_home: bool = False) -> TargetPath:
        """The path of an offered target (``via_joints_deg``, ``approach_joints_deg``)."""
        approach = target.get("approach_joints_deg")
        return cls(
            tuple(tuple(float(v) for v in q) for q in target.get("via_joints_deg") or ()),
            None if approach is None else tuple(float(v) for v in approach),
            from_home,
        )


NO_PATH = TargetPath()
"""A target offered without a path: moved to directly from where the robot is."""


class Instrument(Protocol):
    """What measures a job's targets: moves the robot along ``path`` to ``joints_deg`` with
    the device at ``position`` and reads the sensors, or raises :class:`TargetFailed`."""

    def reading(
        self, target_id: int, joints_deg: Any, position: int, kind: str, path: TargetPath
    ) -> Reading: ...


@dataclass
class CellCounters:
    """Progress since start (what a cell's ``state_file`` holds)."""

    sim_time_s: float = 0.0
    cycles: int = 0
    checks_run: int = 0
    calibration_jobs_run: int = 0
    jobs_completed: int = 0
    jobs_failed: int = 0
    jobs_abandoned: int = 0
    readings_measured: int = 0
    moves_checked: int = 0  # targets' paths checked for collisions (a simulated cell)
    moves_refused: int = 0  # of those, refused: a joint move would collide
    moves_unchecked: int = 0  # targets offered without a path, moved to as told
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

    def line(self) -> str:
        """``job 7 check @1: completed, 6 measured, 6 posted, 0 replayed, 6 on the server``."""
        server = (
            f", {self.server_n_readings} on the server"
            if self.server_n_readings is not None
            else ""
        )
        extra = f": {self.reason}" if self.reason else ""
        return (
            f"job {self.job_id} {self.kind} @{self.position}: {self.state}, {self.measured} "
            f"measured, {self.posted} posted, {self.replayed} replayed{server}{extra}"
        )


@dataclass
class _Tally:
    measured: int = 0
    posted: int = 0
    replayed: int = 0

    def add(self, stored_replayed: tuple[int, int]) -> None:
        self.posted += stored_replayed[0]
        self.replayed += stored_replayed[1]


class _Sender:
    """Posts recorded batches in order in a thread of its own; ``error`` is the first call
    that raised (the batches after it are not posted); :meth:`drain` waits for the queue and
    raises that error."""

    def __init__(self, send: Callable[[BatchRecord], tuple[int, int]], tally: _Tally) -> None:
        self._send, self._tally = send, tally
        self._queue: queue.Queue[BatchRecord | None] = queue.Queue()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="readings-sender", daemon=True)
        self._thread.start()

    def put(self, rec: BatchRecord) -> None:
        self._queue.put(rec)

    def _run(self) -> None:
        while (rec := self._queue.get()) is not None:
            if self.error is not None:
                continue  # stays in the journal: the next run posts it
            try:
                self._tally.add(self._send(rec))
            except BaseException as exc:  # handed to the job's thread by drain()
                self.error = exc

    def close(self) -> None:
        """No more batches: the thread ends after the queued ones."""
        self._queue.put(None)

    def drain(self) -> None:
        self.close()
        self._thread.join()
        if self.error is not None:
            raise self.error


class JobRunner:
    """Runs offered jobs through ``client`` with ``journal``, counting into ``counters``.

    batch_size : readings per post (None: one batch per job); should_stop : asked before each
    target (True: post what was measured, leave the job running); after_target : called after
    each target is measured (a simulated cell lets its time pass there); log : event lines;
    post_in_background : post the batches while the next targets are measured (module doc).
    """

    def __init__(
        self,
        client: GatewayClient,
        journal: BatchJournal,
        counters: CellCounters | None = None,
        *,
        batch_size: int | None = None,
        should_stop: Callable[[], bool] = lambda: False,
        after_target: Callable[[], None] = lambda: None,
        log: Callable[[str], None] = lambda line: None,
        post_in_background: bool = False,
    ) -> None:
        self.client, self.journal = client, journal
        self.post_in_background = post_in_background
        self.counters = counters if counters is not None else CellCounters()
        self.batch_size = batch_size
        self._should_stop, self._after_target, self._log = should_stop, after_target, log

    def run(self, job: dict[str, Any], instrument: Instrument) -> JobReport:
        """Run one offered job (``job_id, kind, position, targets``): replay unanswered
        batches, measure the targets without an answered reading, post them in batches, then
        complete (or fail with the reason)."""
        job_id, kind = int(job["job_id"]), str(job["kind"])
        position = int(job.get("position") or 1)
        if kind == "check":
            self.counters.checks_run += 1
        else:
            self.counters.calibration_jobs_run += 1
        tally = _Tally()

        def finish(state: str, reason: str = "", n_server: Any = None) -> JobReport:
            return self._finish(JobReport(
                job_id, kind, position, state, tally.measured, tally.posted, tally.replayed,
                reason, None if n_server is None else int(n_server),
            ))  # fmt: skip

        sender = _Sender(self._send, tally) if self.post_in_background else None

        def post(body: list[dict[str, Any]]) -> None:
            if sender is None:
                tally.add(self._post(job_id, body))
            else:
                key = batch_key(job_id, [int(r["target_id"]) for r in body])
                sender.put(self.journal.begin(key, job_id, body))

        try:
            for rec in self.journal.pending(job_id):
                tally.add(self._send(rec))
            done = self.journal.posted_targets(job_id)
            todo = [t for t in job["targets"] if int(t["target_id"]) not in done]
            size = self.batch_size or max(len(todo), 1)
            batch: list[dict[str, Any]] = []
            for i, t in enumerate(todo):
                if self._should_stop() or (sender is not None and sender.error is not None):
                    break  # asked to stop: post what was measured, leave the job running
                path = TargetPath.of(t, from_home=i == 0)
                try:
                    r = instrument.reading(
                        int(t["target_id"]), t["joints_deg"], position, kind, path
                    )
                except TargetFailed as exc:
                    if sender is not None:
                        sender.drain()  # what was recorded before the failure is posted
                    out = self.client.fail(job_id, exc.reason[:1000])
                    return finish("failed", exc.reason, out.get("n_readings"))
                finally:
                    tally.measured += 1
                    self._after_target()
                batch.append(r.body())
                if len(batch) >= size:
                    post(batch)
                    batch = []
            if batch:
                post(batch)
            if sender is not None:
                sender.drain()
            if tally.measured < len(todo):
                return finish(
                    "interrupted", "stopped before its last targets; the job stays running"
                )
            out = self.client.complete(job_id)
        except GatewayError as exc:
            if exc.status == 422:  # the service refused a batch: say why on the job, go on
                reason = f"the service refused the readings: {exc.detail} ({exc.field})"
                out = self.client.fail(job_id, reason[:1000])
                return finish("failed", reason, out.get("n_readings"))
            if exc.status not in (404, 409):
                raise
            return finish("abandoned", exc.detail)
        finally:
            if sender is not None:
                sender.close()
        return finish("completed", "", out.get("n_readings"))

    def _post(self, job_id: int, body: list[dict[str, Any]]) -> tuple[int, int]:
        key = batch_key(job_id, [int(r["target_id"]) for r in body])
        return self._send(self.journal.begin(key, job_id, body))

    def _send(self, rec: BatchRecord) -> tuple[int, int]:
        """Post a recorded batch (same key, same body). Returns (stored now, replayed)."""
        try:
            out = self.client.post_readings(rec.job_id, rec.body, rec.key)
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
        stored = int(out.get("stored", 0))
        if out.get("replayed"):
            self.counters.batches_replayed += 1
            return 0, stored
        self.counters.readings_posted += stored
        return stored, 0

    def _finish(self, rep: JobReport) -> JobReport:
        c = self.counters
        if rep.state == "completed":
            c.jobs_completed += 1
        elif rep.state == "failed":
            c.jobs_failed += 1
        elif rep.state == "abandoned":
            c.jobs_abandoned += 1
        c.last_job = asdict(rep)
        return rep
