"""PNG plots of the simulation studies (matplotlib, imported only when plotting)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

LABELS = {"multical": "MultiCal", "3dm": "3DM", "6dm": "6DM", "1dm": "1DM", "cpa": "CPA"}
MARKERS = {"multical": "o", "3dm": "s", "6dm": "^", "1dm": "v", "cpa": "D"}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _rows(summary: Sequence[dict[str, Any]], study: str) -> list[dict[str, Any]]:
    return [s for s in summary if s["study"] == study]


def plot_compare(summary: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    """fig-s3.png (mean error against sigma1 and sigma2, every method) and
    table4.png (mean error against the number of configurations, the paper's devices)."""
    plt = _pyplot()
    written = []
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, study, xlabel in (
        (axes[0], "sigma1", "measurement noise sigma1 (mm), sigma2 = 0"),
        (axes[1], "sigma2", "joint noise sigma2 (deg), sigma1 = 0"),
    ):
        rows = _rows(summary, study)
        for m in LABELS:
            rs = [r for r in rows if r["method"] == m]
            if rs:
                x = [float(r["setting"]) for r in rs]
                ax.plot(x, [r["mean_mm"] for r in rs], marker=MARKERS[m], label=LABELS[m])
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("mean position error after calibration (mm)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend()
    fig.suptitle("Five methods on the same virtual TX90 (ideal robot, 30 configurations)")
    fig.tight_layout()
    p = out_dir / "fig-s3.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    written.append(p)

    rows = _rows(summary, "configurations")
    if rows:
        fig, ax = plt.subplots(figsize=(6, 4.2))
        for m in LABELS:
            rs = [r for r in rows if r["method"] == m]
            if rs:
                x = [int(r["setting"]) for r in rs]
                ax.plot(x, [r["mean_mm"] for r in rs], marker=MARKERS[m], label=LABELS[m])
        ax.set_yscale("log")
        ax.set_xlabel("configurations (1DM: times its factor; CPA: n // 6 per joint)")
        ax.set_ylabel("mean position error (mm)")
        ax.set_title("Ideal robot, sigma1 0.01 mm, sigma2 0.001 deg")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        fig.tight_layout()
        p = out_dir / "configurations.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        written.append(p)

    rows = _rows(summary, "table4")
    if rows:
        fig, ax = plt.subplots(figsize=(6, 4.2))
        for m in ("3dm", "6dm", "multical"):
            rs = [r for r in rows if r["method"] == m]
            if rs:
                x = [int(r["setting"]) for r in rs]
                ax.plot(x, [r["mean_mm"] for r in rs], marker=MARKERS[m], label=LABELS[m])
        ax.set_xlabel("configurations")
        ax.set_ylabel("mean position error (mm)")
        ax.set_title("The paper's devices on the realistic robot (Table 4)")
        ax.grid(True, alpha=0.3)
        ax.legend()
        fig.tight_layout()
        p = out_dir / "table4.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        written.append(p)
    return written


def plot_rods(summary: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    """rods.png: mean error per rod in each setting, beside the paper's Table 3."""
    from multical.simulate.paper import TABLE3_MEAN_MM

    plt = _pyplot()
    rows = _rows(summary, "rods")
    rods = list(dict.fromkeys(r["rod"] for r in rows))
    settings = list(dict.fromkeys(r["setting"] for r in rows))
    x = np.arange(len(rods))
    width = 0.8 / max(1, len(settings))
    fig, ax = plt.subplots(figsize=(11, 4.5))
    for i, setting in enumerate(settings):
        by_rod = {r["rod"]: r["mean_mm"] for r in rows if r["setting"] == setting}
        offset = (i - (len(settings) - 1) / 2) * width
        ax.bar(x + offset, [by_rod.get(r, np.nan) for r in rods], width, label=setting)
    ax.set_xticks(x, rods, rotation=30)
    ax.set_ylabel("simulated mean error (mm)")
    ax2 = ax.twinx()
    ax2.plot(x, [TABLE3_MEAN_MM.get(r, np.nan) for r in rods], "k*--", label="paper (real)")
    ax2.set_ylabel("paper Table 3 mean error (mm)")
    ax.legend(loc="upper left")
    ax2.legend(loc="upper right")
    ax.set_title("MultiCal with the ten rods of Table 3 (30 configurations)")
    fig.tight_layout()
    p = out_dir / "rods.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return [p]


def plot_positions(summary: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    """positions.png: mean and max error against the number of fixture positions."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for study, label in (("positions-ideal", "sensor only"), ("positions", "paper device")):
        rows = _rows(summary, study)
        if not rows:
            continue
        x = [int(r["setting"]) for r in rows]
        ax.plot(x, [r["mean_mm"] for r in rows], "o-", label=f"{label}: mean")
        ax.plot(x, [r["max_mm"] for r in rows], "s--", label=f"{label}: max")
        ax.set_xticks(x)
    ax.set_yscale("log")
    ax.set_xlabel("fixture positions used (30 configurations in all)")
    ax.set_ylabel("position error after calibration (mm)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = out_dir / "positions.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return [p]
