"""Shared timing harness: interleaved rounds against a baseline measured side by side.

The machine is shared and noisy, so absolute times drift between runs and even within one.
Every round therefore runs every contender on every case, in a shuffled order, back to back;
a contender's time for a round is its median over the cases of that round, and the speed-up
is taken per round (baseline / contender of the same round) before any statistic is taken.
Medians, not means: on a loaded machine a call is now and then preempted for a scheduler
slice (several ms), which inflates a 1 ms call far more than a 15 ms one; a mean lets a few
such calls decide the ratio.
Reported: medians over rounds, and the median with the 10th-90th percentile of the per-round
ratios. The garbage collector is off inside a round and run between rounds.
"""

from __future__ import annotations

import ctypes
import gc
import glob
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

console = Console(stderr=True)
"""Progress and diagnostics go to stderr; stdout carries only the result table."""


@dataclass
class Rounds:
    """Seconds per call, ``times[name]`` of shape (rounds, cases)."""

    times: dict[str, np.ndarray]

    def per_round(self, name: str) -> np.ndarray:
        """(rounds,) median seconds per call of each round (over its cases)."""
        return np.median(self.times[name], axis=1)

    def median_ms(self, name: str) -> float:
        return float(np.median(self.per_round(name)) * 1e3)

    def ratio(self, baseline: str, contender: str) -> dict[str, float]:
        """Speed-up of ``contender`` over ``baseline``: per-round ratio, median and 10-90 %."""
        r = self.per_round(baseline) / self.per_round(contender)
        p10, p50, p90 = np.percentile(r, [10, 50, 90])
        return {"median": float(p50), "p10": float(p10), "p90": float(p90)}


def run_rounds(
    contenders: Mapping[str, Callable[[Any], object]],
    cases: Sequence[Any],
    rounds: int,
    *,
    label: str,
    seed: int = 20240,
    progress: bool = True,
    clock: Callable[[], int] = time.perf_counter_ns,
) -> Rounds:
    """Time every contender on every case, ``rounds`` times, interleaved and shuffled.

    One untimed warm-up round comes first (imports, caches, BLAS thread start-up).
    ``clock`` (ns): wall time by default; ``time.thread_time_ns`` counts only the CPU time of
    the calling thread, which a machine busy with other processes disturbs far less (for
    single-threaded code: hold BLAS to one thread).
    """
    names = list(contenders)
    rng = np.random.default_rng(seed)
    times = {n: np.empty((rounds, len(cases))) for n in names}
    for case in cases:  # warm-up
        for n in names:
            contenders[n](case)
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("rounds"),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=console, transient=False, disable=not progress) as bar:
        task = bar.add_task(label, total=rounds)
        for i in range(rounds):
            gc.collect()
            gc.disable()
            try:
                for j, case in enumerate(cases):
                    for k in rng.permutation(len(names)):
                        n = names[k]
                        fn = contenders[n]
                        t0 = clock()
                        fn(case)
                        times[n][i, j] = (clock() - t0) * 1e-9
            finally:
                gc.enable()
            bar.advance(task)
    return Rounds(times)


class OpenBLAS:
    """numpy's bundled OpenBLAS, asked through ctypes (no threadpoolctl here); None-safe."""

    def __init__(self) -> None:
        self.lib: ctypes.CDLL | None = None
        self.suffix = ""
        libdir = Path(np.__file__).resolve().parent.parent / "numpy.libs"
        for path in sorted(glob.glob(str(libdir / "libscipy_openblas*.so"))):
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            for suffix in ("64_", ""):
                if hasattr(lib, f"scipy_openblas_get_num_threads{suffix}"):
                    self.lib, self.suffix = lib, suffix
                    return

    def _fn(self, name: str) -> Any:
        assert self.lib is not None
        return getattr(self.lib, f"scipy_openblas_{name}{self.suffix}")

    def corename(self) -> str | None:
        if self.lib is None:
            return None
        fn = self._fn("get_corename")
        fn.restype = ctypes.c_char_p
        return str(fn().decode())

    def threads(self) -> int | None:
        return None if self.lib is None else int(self._fn("get_num_threads")())

    @contextmanager
    def limit(self, n: int) -> Iterator[None]:
        """Run with ``n`` BLAS threads (no-op if OpenBLAS cannot be reached)."""
        before = self.threads()
        if before is None:
            yield
            return
        self._fn("set_num_threads")(ctypes.c_int(n))
        try:
            yield
        finally:
            self._fn("set_num_threads")(ctypes.c_int(before))


openblas = OpenBLAS()


def fmt_ratio(r: dict[str, float]) -> str:
    return f"{r['median']:.1f}x ({r['p10']:.1f}-{r['p90']:.1f})"
