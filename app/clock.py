"""One clock for the plant's events: checks, schedules, alarms, jobs, trends and forecasts.

The service asks :func:`now` for the time of everything that happens in the plant; the app
factory (and ``multical worker``) installs the clock the settings name (``MULTICAL_CLOCK_FILE``,
empty: the system clock). Three kinds:

- :class:`SystemClock`: real UTC time (production).
- :class:`SimulatedClock`: starts at a given instant and runs ``scale`` simulated seconds per
  wall second (0: stands still); :meth:`~SimulatedClock.advance` moves it on, so a test can
  step through days without waiting.
- :class:`SharedClock`: a simulated clock whose anchor lives in a small JSON file
  (``multical.clock/1``), so that several processes run on one time: the demo writes it (and
  changes its scale: real speed while a recalibration waits for a person), its server,
  workers and virtual cells read it.

Connection liveness stays on the wall clock (:func:`wall_now`): login sessions, token expiry and
gateway heartbeats are about real seconds whatever the plant's time. A test may install a
wall clock of its own (:func:`install_wall`, ``MULTICAL_WALL_CLOCK_FILE``: a
:class:`SharedClock` file at scale 1) and advance it past a timeout instead of waiting it
out; without one it is the system's UTC time.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

FORMAT = "multical.clock/1"


class Clock(Protocol):
    def now(self) -> dt.datetime:
        """The current time, timezone-aware UTC."""
        ...


def wall_now() -> dt.datetime:
    """Real UTC time, whatever plant clock is installed (sessions, tokens, heartbeats); a
    test's wall clock if one is installed (:func:`install_wall`)."""
    return dt.datetime.now(dt.UTC) if _wall is None else _wall.now()


class SystemClock:
    def now(self) -> dt.datetime:
        return wall_now()


def _aware(t: dt.datetime, name: str) -> dt.datetime:
    if t.tzinfo is None:
        raise ValueError(f"{name}: give a timezone-aware datetime (e.g. with tzinfo=dt.UTC)")
    return t.astimezone(dt.UTC)


def _check_scale(scale: float) -> float:
    if not scale >= 0:
        raise ValueError(f"scale is {scale}; give simulated seconds per wall second >= 0")
    return float(scale)


class SimulatedClock:
    """Simulated time from ``start``, ``scale`` simulated seconds per wall second.

    scale 0 stands still until :meth:`advance` (what tests use); wall : the wall seconds source
    (``time.monotonic``). Thread-safe.
    """

    def __init__(
        self,
        start: dt.datetime | None = None,
        scale: float = 0.0,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        self._wall = wall
        self._lock = threading.Lock()
        self._sim0 = _aware(start, "start") if start is not None else wall_now()
        self._wall0 = wall()
        self._scale = _check_scale(scale)

    @property
    def scale(self) -> float:
        return self._scale

    def now(self) -> dt.datetime:
        with self._lock:
            return self._sim0 + dt.timedelta(seconds=(self._wall() - self._wall0) * self._scale)

    def advance(self, seconds: float) -> dt.datetime:
        """Move the clock on by ``seconds`` simulated seconds (>= 0); returns the new time."""
        if not seconds >= 0:
            raise ValueError(f"seconds is {seconds}; a clock only moves forward")
        with self._lock:
            self._sim0 += dt.timedelta(seconds=seconds)
            return self._sim0 + dt.timedelta(seconds=(self._wall() - self._wall0) * self._scale)

    def set_scale(self, scale: float) -> None:
        """Run at ``scale`` from now on (the time so far is kept)."""
        scale = _check_scale(scale)
        with self._lock:
            w = self._wall()
            self._sim0 += dt.timedelta(seconds=(w - self._wall0) * self._scale)
            self._wall0, self._scale = w, scale


class SharedClock:
    """A simulated clock in a file that several processes read (and one writes).

    The file holds the anchor ``{"format": "multical.clock/1", "wall_s": t0, "sim_s": s0,
    "scale": x}``: at Unix wall time t0 the simulated time was s0 (Unix seconds), and it runs x
    simulated seconds per wall second. Readers re-read it when it changes; :meth:`set_scale`
    and :meth:`advance` rewrite it atomically. Wall time is ``time.time`` (the one source all
    processes of a machine share).
    """

    def __init__(self, path: Path, wall: Callable[[], float] = time.time) -> None:
        self.path = Path(path)
        self._wall = wall
        self._lock = threading.Lock()
        self._stamp: tuple[int, int] | None = None
        self._anchor = (0.0, 0.0, 1.0)
        self._load()

    @classmethod
    def create(
        cls, path: Path, start: dt.datetime | None = None, scale: float = 1.0
    ) -> SharedClock:
        """Write a new clock file starting at ``start`` (default: now) and open it."""
        sim0 = _aware(start, "start") if start is not None else wall_now()
        _write(Path(path), time.time(), sim0.timestamp(), _check_scale(scale))
        return cls(path)

    def _load(self) -> None:
        st = self.path.stat()  # FileNotFoundError names the path: the setting is wrong
        stamp = (st.st_mtime_ns, st.st_size)
        if stamp == self._stamp:
            return
        doc = json.loads(self.path.read_text())
        if doc.get("format") != FORMAT:
            raise ValueError(f"{self.path}: not a {FORMAT} clock file")
        self._anchor = (float(doc["wall_s"]), float(doc["sim_s"]), float(doc["scale"]))
        self._stamp = stamp

    def _sim_s(self, wall_s: float) -> float:
        w0, s0, scale = self._anchor
        return s0 + (wall_s - w0) * scale

    @property
    def scale(self) -> float:
        with self._lock:
            self._load()
            return self._anchor[2]

    def now(self) -> dt.datetime:
        with self._lock:
            self._load()
            return dt.datetime.fromtimestamp(self._sim_s(self._wall()), dt.UTC)

    def set_scale(self, scale: float) -> None:
        scale = _check_scale(scale)
        with self._lock:
            self._load()
            w = self._wall()
            _write(self.path, w, self._sim_s(w), scale)
            self._load()

    def advance(self, seconds: float) -> dt.datetime:
        if not seconds >= 0:
            raise ValueError(f"seconds is {seconds}; a clock only moves forward")
        with self._lock:
            self._load()
            w = self._wall()
            _write(self.path, w, self._sim_s(w) + seconds, self._anchor[2])
            self._load()
            return dt.datetime.fromtimestamp(self._sim_s(w), dt.UTC)


def _write(path: Path, wall_s: float, sim_s: float, scale: float) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps({"format": FORMAT, "wall_s": wall_s, "sim_s": sim_s, "scale": scale}))
    os.replace(tmp, path)


def from_file(clock_file: str | os.PathLike[str] | None) -> Clock:
    """The clock a setting names: a :class:`SharedClock` file, or the system clock (empty)."""
    return SharedClock(Path(clock_file)) if clock_file else SystemClock()


# a reading's measured_at may lie this far after the server's now (cell and server clocks
# disagree by this much at most); earlier times are taken as they are: a gateway replays its
# journal after an outage with the times it measured at (docs/gateway.md, "Time")
MEASURED_AT_TOLERANCE_S = 300.0


def measured_at_problem(
    measured_at: dt.datetime, now: dt.datetime, tolerance_s: float = MEASURED_AT_TOLERANCE_S
) -> str | None:
    """Why a reading's measured_at cannot be the time the cell measured it, or None."""
    if measured_at.tzinfo is None:
        return "has no time zone; send ISO 8601 with an offset (e.g. 2026-12-16T08:00:00Z)"
    ahead_s = (measured_at - now).total_seconds()
    if ahead_s > tolerance_s:
        return (
            f"is {ahead_s:.0f} s after the server's time {now.isoformat()}; synchronise the "
            f"cell's clock (NTP): they may be at most {tolerance_s:g} s apart"
        )
    return None


_current: Clock = SystemClock()
_wall: Clock | None = None


def install_wall(clock: Clock | None) -> None:
    """Make ``clock`` the process's wall clock (None: the system's), the app factory and
    ``multical worker`` from ``MULTICAL_WALL_CLOCK_FILE``: tests only."""
    global _wall
    _wall = clock


def wall_from_file(wall_clock_file: str | os.PathLike[str] | None) -> Clock | None:
    """The wall clock a setting names: a :class:`SharedClock` file, or None (the system's)."""
    return SharedClock(Path(wall_clock_file)) if wall_clock_file else None


def install(clock: Clock) -> None:
    """Make ``clock`` the process's plant clock (the app factory and ``multical worker``)."""
    global _current
    _current = clock


def current() -> Clock:
    return _current


def now() -> dt.datetime:
    """The plant's time now, on the installed clock."""
    return _current.now()


def rate() -> float:
    """Plant seconds per wall second on the installed clock now (1 for the system clock; a
    simulation's scale): a page that counts on from the server's time counts at this rate."""
    scale = getattr(_current, "scale", None)
    return 1.0 if scale is None else float(scale)
