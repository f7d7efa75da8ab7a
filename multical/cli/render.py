"""Terminal rendering of results (rich)."""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from rich.console import Console
from rich.table import Table

from multical.identify.result import CalibrationResult
from multical.measurement.session import Session
from multical.validation import AccuracyStats

if TYPE_CHECKING:
    from rich.progress import Progress


@lru_cache(maxsize=1)
def console() -> Console:
    return Console(highlight=False)


def progress(transient: bool = False) -> Progress:
    """The CLI's progress bar: description, bar, done/total, elapsed time (``transient``:
    removed when done)."""
    # Imported here: rich.progress is ~15 ms of start-up that `multical calibrate` (no bar)
    # does not need.
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console(),
        transient=transient,
    )


def _is_angle(name: str) -> bool:
    return name.startswith(("dtheta", "dalpha", "dbeta", "W_r"))


def calibration_summary(result: CalibrationResult, session: Session, output: str | None) -> None:
    c = console()
    k = len(result.names) - 6
    t = Table(title=f"Identified MDH errors ({session.robot.model}, {session.n_readings} readings)")
    t.add_column("error")
    t.add_column("value", justify="right")
    t.add_column("± 1 sigma", justify="right")
    t.add_column("unit")
    for name, v, se in zip(result.names[:k], result.x[:k], result.std_errors[:k], strict=True):
        ang = _is_angle(name)
        f = np.rad2deg if ang else (lambda x: x)
        se_s = "n/a" if not np.isfinite(se) else f"{f(se):.5f}"
        t.add_row(name, f"{f(v):+.5f}", se_s, "deg" if ang else "mm")
    c.print(t)
    o = result.observability
    rs = result.residual_stats()
    c.print(
        f"observability O1 {o.O1:.4f}  O2 {o.O2:.4f}  O3 {o.O3:.4f}  "
        f"condition {o.condition_number:.1f}"
        f"  rank {result.rank}/{len(result.names)}"
    )
    c.print(
        f"residuals rms {rs['rms_mm'] * 1000:.1f} um, max {rs['max_mm'] * 1000:.1f} um; "
        f"noise estimate {rs['sigma_mm'] * 1000:.1f} um per axis; solver: {result.message} "
        f"({result.iterations} iterations)"
    )
    _left_out(result, session)
    for w in result.warnings:
        c.print(f"[yellow]warning:[/] {w}")
    if output:
        c.print(f"wrote {output}")


def _left_out(result: CalibrationResult, session: Session) -> None:
    """The errors not identified and why (from the model's structure)."""
    from multical.identify.identifiability import structural_error_set

    identified = set(result.names)
    es = structural_error_set(session.tcp_mdh, session.robot.joint_limits_rad)
    why = [f"{n} ({r})" for n, r in es.left_out.items() if n not in identified]
    if why:
        console().print("left out (not identifiable from the structure): " + "; ".join(why))


def accuracy_table(rows: dict[str, AccuracyStats], title: str = "TCP position error (mm)") -> None:
    t = Table(title=title)
    for col in ("model", "mean", "max", "median", "std", "n"):
        t.add_column(col, justify="right" if col != "model" else "left")
    for label, s in rows.items():
        t.add_row(
            label,
            f"{s.mean_mm:.3f}",
            f"{s.max_mm:.3f}",
            f"{s.median_mm:.3f}",
            f"{s.std_mm:.3f}",
            str(s.n),
        )
    console().print(t)
