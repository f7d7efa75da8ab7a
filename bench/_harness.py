"""Shared timing harness: interleaved rounds against a baseline measured side by side.

The machine is shared and noisy, so absolute times drift between runs and even within one.
Every round therefore runs every contender on every case, in a shuffled order, back to back;
a contender's time for a round is its mean over the cases of that round, and the speed-up is
taken per round (baseline / contender of the same round) before any statistic is taken.
Reported: medians over rounds, and the median with the 10th-90th percentile of the per-round
ratios. The garbage collector is off inside a round and run between rounds.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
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
        """(rounds,) mean seconds per call of each round."""
        return self.times[name].mean(axis=1)

    def median_ms(self, name: str) -> float:
        return float(np.median(self.per_round(name)) * 1e3)

    def ratio(self, baseline: str, contender: str) -> dict[str, float]:
        """Speed-up of ``contender`` over ``baseline``: per-round ratio, median and 10-90 %."""
        r = self.per_round(baseline) / self.per_round(contender)
        p10, p50, p90 = np.percentile(r, [10, 50, 90])
        return {"median": float(p50), "p10": float(p10), "p90": float(p90)}


def run_rounds(
    contenders: dict[str, Callable[[Any], object]],
    cases: Sequence[Any],
    rounds: int,
    *,
    label: str,
    seed: int = 20240,
    progress: bool = True,
) -> Rounds:
    """Time every contender on every case, ``rounds`` times, interleaved and shuffled.

    One untimed warm-up round comes first (imports, caches, BLAS thread start-up).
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
                        t0 = time.perf_counter_ns()
                        fn(case)
                        times[n][i, j] = (time.perf_counter_ns() - t0) * 1e-9
            finally:
                gc.enable()
            bar.advance(task)
    return Rounds(times)


def fmt_ratio(r: dict[str, float]) -> str:
    return f"{r['median']:.1f}x ({r['p10']:.1f}-{r['p90']:.1f})"
