"""Design studies: rod geometry (the paper's Table 3) and fixture placement.

Each design point builds the pool for that design and lets DETMAX choose ``n`` (default 30,
as Table 3) configurations; its figure is the best O1 (our scaling: angles at 1 m, so the
absolute values differ from the paper's, the ranking is what compares).

Fixture placement: the fixture lies horizontal with its long side (W's y axis) across the
radial direction; its centre (the mean of the datum points) at ``distance_mm`` from axis 1
along the base x axis, the datum plane at ``height_mm`` in the base frame.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from multical.planning.collision import Cell
from multical.planning.design import design_rows
from multical.planning.detmax import detmax
from multical.planning.plan import fixture_pose
from multical.planning.pool import generate_pool
from multical.robots.model import Robot
from multical.robots.rod import Rod

Array = NDArray[np.float64]

PAPER_TABLE3_OI = {
    (125, 200, 90): 1.432,
    (125, 350, 90): 1.604,
    (125, 500, 90): 1.716,
    (275, 425, 90): 1.828,
    (425, 650, 90): 1.937,
    (100, 100, 135): 0.975,
    (150, 150, 135): 1.341,
    (200, 200, 135): 1.473,
    (250, 300, 135): 1.595,
    (350, 450, 135): 1.654,
}
"""The paper's Table 3: OI of 30 configurations per rod (l1_mm, l2_mm, gamma_deg)."""


@dataclass(frozen=True)
class DesignPoint:
    label: str
    pool_size: int
    O1: float
    reference: float | None = None


def best_o1(
    robot: Robot, rod: Rod, cell: Cell, n: int, restarts: int = 3, seed: int = 0
) -> tuple[float, int]:
    """(best O1 of n configurations, pool size) for one design; O1 = 0 if the pool is short."""
    pool = generate_pool(robot, rod, cell)
    if len(pool) < n:
        return 0.0, len(pool)
    G = design_rows(rod.tcp_mdh(robot.mdh), pool.q_rad, cell.T_base_W)
    sel = detmax(G, n, restarts=restarts, polish=True, rng=np.random.default_rng(seed))
    return sel.observability.O1, len(pool)


def rod_study(
    robot: Robot,
    cell: Cell,
    rods: Sequence[tuple[float, float, float]] | None = None,
    n: int = 30,
    restarts: int = 3,
    progress: Callable[[], None] | None = None,
) -> list[DesignPoint]:
    """Best O1 per rod (default: the paper's ten rods of Table 3, with its OI as reference)."""
    out = []
    for geo in rods if rods is not None else list(PAPER_TABLE3_OI):
        o1, size = best_o1(robot, Rod(*geo), cell, n, restarts)
        key = tuple(round(v) for v in geo)
        label = "-".join(f"{v:g}" for v in geo)
        out.append(DesignPoint(label, size, o1, PAPER_TABLE3_OI.get(key)))  # type: ignore[arg-type]
        if progress:
            progress()
    return out


def fixture_study(
    robot: Robot,
    rod: Rod,
    fixture_W_mm: Array,
    distances_mm: Sequence[float] = (300.0, 350.0, 400.0, 450.0),
    heights_mm: Sequence[float] = (-200.0, -150.0, -100.0, -50.0, 0.0, 50.0, 100.0),
    n: int = 30,
    restarts: int = 3,
    progress: Callable[[], None] | None = None,
) -> Array:
    """(len(distances), len(heights)) best O1 per fixture placement (module doc)."""
    P = np.asarray(fixture_W_mm, dtype=float)
    centre = P.mean(axis=0)
    out = np.zeros((len(distances_mm), len(heights_mm)))
    for i, dist in enumerate(distances_mm):
        for j, h in enumerate(heights_mm):
            origin = np.array([dist - centre[0], -centre[1], h])
            cell = Cell(fixture_pose(origin, 0.0), P)
            out[i, j] = best_o1(robot, rod, cell, n, restarts)[0]
            if progress:
                progress()
    return out


def rank_agreement(points: list[DesignPoint]) -> float | None:
    """Spearman rank correlation of our O1 with the paper's OI over the rods that have one."""
    pairs = [(p.O1, p.reference) for p in points if p.reference is not None]
    if len(pairs) < 3:
        return None
    from scipy.stats import spearmanr

    ours, ref = zip(*pairs, strict=True)
    return float(spearmanr(ours, ref).statistic)


def plot_rod_study(points: list[DesignPoint], path: str | Path) -> None:
    """Bar chart of the best O1 per rod beside the paper's OI (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    x = np.arange(len(points))
    ax.bar(x - 0.2, [p.O1 for p in points], 0.4, label="MultiCal plan O1 (ours, scaled at 1 m)")
    ax.set_ylabel("O1 (ours)")
    ax.set_xticks(x, [p.label for p in points], rotation=30, ha="right")
    if any(p.reference is not None for p in points):
        ax2 = ax.twinx()
        ref = [p.reference if p.reference is not None else np.nan for p in points]
        ax2.bar(x + 0.2, ref, 0.4, color="tab:orange", label="paper Table 3 OI")
        ax2.set_ylabel("OI (paper)")
    fig.legend(loc="lower center", ncol=2, frameon=False)
    ax.set_title("Best O1 of 30 configurations per rod l1-l2-gamma")
    fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_fixture_study(
    o1: Array, distances_mm: Sequence[float], heights_mm: Sequence[float], path: str | Path
) -> None:
    """Heat map of the best O1 over fixture distance and height (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    im = ax.imshow(o1.T, origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(distances_mm)), [f"{d:g}" for d in distances_mm])
    ax.set_yticks(range(len(heights_mm)), [f"{h:g}" for h in heights_mm])
    ax.set_xlabel("fixture centre distance from axis 1 (mm)")
    ax.set_ylabel("datum height in the base frame (mm)")
    for i in range(o1.shape[0]):
        for j in range(o1.shape[1]):
            ax.text(i, j, f"{o1[i, j]:.3f}", ha="center", va="center", color="w", fontsize=8)
    fig.colorbar(im, label="best O1 of 30 configurations")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
