"""Run every benchmark against its baseline and print a markdown table.

    .venv/bin/python bench/run.py            # what `make bench` runs; writes nothing
    .venv/bin/python bench/run.py --write    # also records the results in docs/benchmarks.md
    .venv/bin/python bench/run.py --quick    # short smoke run (fewer sessions and rounds)

Run from the repository root. A full run takes well under two minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import calibrate
import fk
import numpy as np
import scipy
from _harness import console, openblas
from baseline import BASELINE_COMMIT

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "benchmarks.md"
BEGIN = "<!-- BEGIN bench/run.py --write: everything up to END is regenerated -->"
END = "<!-- END bench/run.py -->"

INTRO = """# Benchmarks

Every benchmark in `bench/` times our code against a baseline measured side by side in the
same run, and reports the ratio; only ratios taken within one run are compared. The section
below is written by `.venv/bin/python bench/run.py --write` (the identification and the batch
FK); the text above it is kept.

"""


# --- machine ---------------------------------------------------------------------------------


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _source_fingerprint() -> str:
    """sha256 of the library's sources (the benchmarked code), without asking git."""
    h = hashlib.sha256()
    for path in sorted((ROOT / "multical").rglob("*.py")):
        h.update(str(path.relative_to(ROOT)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:12]


def _commit() -> str:
    """The commit the run was made at, and whether the library's sources differ from it."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short=7", "HEAD"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "multical"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (no git checkout)"
    return f"{head}" + (" with uncommitted changes in multical/" if dirty else "")


def machine() -> dict[str, Any]:
    import roboticstoolbox

    return {
        "nproc": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else os.cpu_count(),
        "cpu": _cpu_model(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "roboticstoolbox": roboticstoolbox.__version__,
        "openblas_coretype_env": os.environ.get("OPENBLAS_CORETYPE"),
        "openblas_core": openblas.corename(),
        "blas_threads": openblas.threads(),
        "threads_env": {
            k: os.environ[k] for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS") if k in os.environ
        },
        "loadavg": os.getloadavg(),
        "source": _source_fingerprint(),
        "commit": _commit(),
    }


def command() -> str:
    """The command line of this run, relative to the repository root where possible."""

    def rel(p: str) -> str:
        a = Path(os.path.abspath(p))
        return str(a.relative_to(ROOT)) if a.is_relative_to(ROOT) else p

    return shlex.join([rel(sys.executable), rel(sys.argv[0]), *sys.argv[1:]])


# --- tables ----------------------------------------------------------------------------------


def _ms(v: float) -> str:
    return f"{v:.3f} ms" if v < 10 else f"{v:.1f} ms"


def _ratio(r: dict[str, float]) -> str:
    return f"**{r['median']:.1f}x** ({r['p10']:.1f}-{r['p90']:.1f})"


def _yes(ok: bool) -> str:
    return "yes" if ok else "**NO**"


def tables(cal: dict[str, Any], fkr: dict[str, Any]) -> str:
    c_ms, f_ms = cal["ms"], fkr["ms"]
    lines = [
        "| benchmark | ours | baseline | speed-up, median (p10-p90) | same answer |",
        "| --- | ---: | ---: | ---: | --- |",
    ]
    for m in ("trf", "lm"):
        lines.append(
            f"| TX90 identification, {cal['readings']} readings: `calibrate` vs "
            f"`least_squares` {m} | {_ms(c_ms['ours'])} | {_ms(c_ms[m])} | "
            f"{_ratio(cal['speedup'][m])} | "
            f"{_yes(all(c[m]['agree'] for c in cal['checks']))} "
            f"(dTCP <= {cal['max_pred_diff_mm'][m]:.0e} mm, dx <= {cal['max_param_diff'][m]:.0e}) |"
        )
    if "speedup_solve_only" in cal:
        for m in ("trf", "lm"):
            lines.append(
                f"| same, ours without the report (`identify.solver.solve`: identification only, "
                f"as `least_squares` returns) vs `least_squares` {m} | {_ms(c_ms['ours_solve'])} | "
                f"{_ms(c_ms[m])} | {_ratio(cal['speedup_solve_only'][m])} | (same solver) |"
            )
    if "speedup_plain_lm" in cal:
        pl = cal["speedup_plain_lm"]
        lines.append(
            f"| yardstick: a plain analytic-Jacobian numpy LM (fresh Jacobian per iteration, no "
            f"report) vs `least_squares` trf / trf with a textbook FK | "
            f"{_ms(c_ms['plain_lm'])} | {_ms(c_ms['trf'])} / {_ms(c_ms['trf_textbook_fk'])} | "
            f"{_ratio(pl['trf'])} / {_ratio(pl['trf_textbook_fk'])} | - |"
        )
    if "trf_textbook_fk" in cal["speedup"]:
        lines.append(
            f"| same, baseline with a textbook FK (five elementary 4x4 per link): `calibrate` vs "
            f"`least_squares` trf | {_ms(c_ms['ours'])} | {_ms(c_ms['trf_textbook_fk'])} | "
            f"{_ratio(cal['speedup']['trf_textbook_fk'])} | "
            f"{_yes(cal['textbook_fk_agree'])} "
            f"(dTCP <= {cal['textbook_fk_max_pred_diff_mm']:.0e} mm) |"
        )
    d = fkr["max_diff"]
    rows = [("fk_pose", "rtb", "poses"), ("fk_tcp", "rtb_tcp", "positions")]
    if "fk_pose_1t" in fkr["ms"]:
        rows.append(("fk_pose_1t", "rtb", "poses, 1 BLAS thread"))
        rows.append(("fk_tcp_1t", "rtb_tcp", "positions, 1 BLAS thread"))
    for ours, base, what in rows:
        diff = d["fk_tcp_mm"] if ours == "fk_tcp" else max(d["position_mm"], d["rotation"])
        name = ours.removesuffix("_1t")
        lines.append(
            f"| FK, {fkr['n_configs']:,} configurations ({what}): `{name}` vs `ETS.eval` | "
            f"{_ms(f_ms[ours])} | {_ms(f_ms[base])} | {_ratio(fkr['speedup'][ours])} | "
            f"{_yes(diff < fk.AGREE_TOL)} (<= {diff:.0e}) |"
        )
    pinned = f"`{BASELINE_COMMIT[:7]}`"
    if "over_baseline" in fkr:  # fk_tcp of the pinned commit (bench/baseline.py), same run
        for key, what in (("fk_tcp", "default BLAS threads"), ("fk_tcp_vs_1t", "1 BLAS thread")):
            if key in fkr["over_baseline"]:
                base = "baseline_fk_tcp" + ("_1t" if key.endswith("1t") else "")
                lines.append(
                    f"| FK, {fkr['n_configs']:,} configurations (positions): `fk_tcp` vs "
                    f"{pinned}'s ({what}) | {_ms(f_ms['fk_tcp'])} | {_ms(f_ms[base])} | "
                    f"{_ratio(fkr['over_baseline'][key])} | "
                    f"{_yes(d['fk_tcp_vs_baseline_mm'] < fk.AGREE_TOL)} |"
                )
    if "over_today" in cal:  # the pinned commit's calibrate / solve (bench/baseline.py)
        for key, ours, base in (
            ("calibrate", "ours", "today"),
            ("solve", "ours_solve", "today_solve"),
        ):
            lines.append(
                f"| TX90 identification, 40 readings: `{key}` vs {pinned}'s | "
                f"{_ms(c_ms[ours])} | {_ms(c_ms[base])} | {_ratio(cal['over_today'][key])} | "
                f"{_yes(cal['same_as_today_ok'])} |"
            )
    lines += [
        "",
        f"Identification: {cal['sessions']} sessions (seeds {cal['seeds'][0]}-{cal['seeds'][-1]}), "
        f"{cal['unknowns']} unknowns, {cal['rounds']} rounds; FK: {fkr['rounds']} rounds. "
        "Times are per solve (identification) or per batch (FK). The FK rows with 1 BLAS thread "
        "run ours with OpenBLAS limited to one thread (the per-link (4, 4) @ (4, 3n) product "
        "is a threaded GEMM; roboticstoolbox is single-threaded C): on a loaded 2-core machine "
        "the threaded "
        "default can be several times slower. "
        f"{pinned}: the library at that commit, loaded by bench/baseline.py.",
        "",
        "Work per solve (median over sessions):",
        "",
        "| solver | iterations | residual / FK evaluations | Jacobian evaluations |",
        "| --- | ---: | ---: | ---: |",
        f"| ours (`calibrate`) | {cal['ours_median_iterations']:g} | "
        f"{cal['ours_median_n_fk']:g} FK | {cal['ours_median_n_jacobian']:g} analytic |",
    ]
    for m in ("trf", "lm"):
        lines.append(
            f"| `least_squares` {m}, 2-point | {cal['median_nfev'][m]:g} steps (nfev) | "
            f"{cal['median_residual_calls'][m]:g} residual calls | "
            f"{cal['median_njev'][m]:g} numeric ({cal['unknowns']} calls each"
            + (", derived from the call count" if m == "lm" else "")
            + ") |"
        )
    lines += [
        "",
        "Same answer per session: max |TCP difference| over 100 workspace configurations, max "
        "|parameter difference|, the cost 0.5 |r|^2 of each solution by the baseline's residual, "
        "and the median ms per solve of the session:",
        "",
        "| seed | trf dTCP (mm) | trf dx | lm dTCP (mm) | lm dx | cost ours | cost trf | cost lm "
        "| calls trf / lm | ours iterations | ms ours / trf / lm |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    per = cal["ms_per_session"]
    for j, c in enumerate(cal["checks"]):
        tr, lm = c["trf"], c["lm"]
        ms = f"{per['ours'][j]:.2f} / {per['trf'][j]:.1f} / {per['lm'][j]:.1f}"
        lines.append(
            f"| {c['seed']} | {tr['pred_diff_mm']:.1e} | {tr['param_diff']:.1e} | "
            f"{lm['pred_diff_mm']:.1e} | {lm['param_diff']:.1e} | {tr['cost_ours']:.12e} | "
            f"{tr['cost_baseline']:.12e} | {lm['cost_baseline']:.12e} | "
            f"{tr['residual_calls']} / {lm['residual_calls']} | {c['ours_iterations']} | {ms} |"
        )
    slow, mean = cal["slow_calls"], cal["ms_mean"]
    lines += [
        "",
        "Noise of this run: calls slower than 3x their session's median: "
        + ", ".join(f"{n} {100 * v:.1f} %" for n, v in slow.items())
        + "; mean ms per solve (all calls, outliers included): "
        + ", ".join(f"{n} {v:.2f}" for n, v in mean.items())
        + ".",
    ]
    start = cal["max_start_diff"]
    excess = [
        (c["trf"]["cost_ours"] - min(c["trf"]["cost_baseline"], c["lm"]["cost_baseline"]))
        / c["trf"]["cost_ours"]
        for c in cal["checks"]
    ]
    n_ours_best = sum(e <= 0 for e in excess)
    worst = max(max(excess), 0.0)
    lines += [
        "",
        f"Ours converged on every session: {_yes(cal['ours_all_success'])}. Both solvers start "
        "from the same Kabsch pose"
        + (f" (max |T0 difference| {start:.0e})." if start is not None else ".")
        + f" Lowest final cost: ours in {n_ours_best} of {len(cal['checks'])} sessions; ours "
        f"ends at most {worst:.0e} (relative) above the lower of trf and lm. Gaps of this size "
        + (
            f"are within ours' stopping rule (predicted decrease < {ftol:g} of the cost) and "
            if (ftol := cal.get("ours_ftol")) is not None
            else "are "
        )
        + "near the cost's round-off (~3 um residuals of ~1 m coordinates): the same optimum.",
    ]
    for c in cal["checks"]:
        for m in ("trf", "lm"):
            d = c[m]
            if not d["agree"]:
                lines.append(
                    f"- seed {c['seed']}, {m}: the solutions DISAGREE; lower cost: "
                    f"{d['lower_cost']} (ours {d['cost_ours']:.15e}, {m} {d['cost_baseline']:.15e})"
                )
    return "\n".join(lines)


def _load(v: tuple[float, ...]) -> str:
    return " / ".join(f"{x:.2f}" for x in v)


def machine_block(m: dict[str, Any], cmd: str, when: str, seconds: float) -> str:
    core = m["openblas_coretype_env"]
    return "\n".join(
        [
            f"- commit: {m['commit']}; date: {when}",
            f"- command (from the repository root): `{cmd}` ({seconds:.0f} s)",
            f"- machine: {m['nproc']} CPUs (nproc), {m['cpu']}; load average (1, 5, 15 min) "
            f"at start {_load(m['loadavg'])}, at the end {_load(m['loadavg_end'])}",
            f"- Python {m['python']}, numpy {m['numpy']}, scipy {m['scipy']}, "
            f"roboticstoolbox-python {m['roboticstoolbox']}",
            f"- OPENBLAS_CORETYPE: {'set to ' + repr(core) if core is not None else 'not set'}"
            + (
                f" (OpenBLAS runs its {m['openblas_core']} kernels, {m['blas_threads']} threads)"
                if m["openblas_core"]
                else ""
            )
            + (
                "; " + ", ".join(f"{k}={v}" for k, v in m["threads_env"].items())
                if m["threads_env"]
                else ""
            ),
            f"- library sources: sha256 {m['source']} (of multical/**/*.py)",
        ]
    )


def write_doc(section: str) -> None:
    block = f"{BEGIN}\n\n{section}\n\n{END}\n"
    if DOC.exists():
        text = DOC.read_text()
        if BEGIN in text and END in text:
            head, rest = text.split(BEGIN, 1)
            tail = rest.split(END, 1)[1].lstrip("\n")
            text = head + block + tail
        else:
            text = text.rstrip("\n") + "\n\n" + block
    else:
        text = INTRO + block
    DOC.parent.mkdir(parents=True, exist_ok=True)
    DOC.write_text(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Benchmarks against their baselines.")
    ap.add_argument(
        "--write", action="store_true", help=f"record the results in {DOC.relative_to(ROOT)}"
    )
    ap.add_argument("--quick", action="store_true", help="short smoke run (fewer sessions, rounds)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)

    m = machine()
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    t0 = time.perf_counter()
    cal = calibrate.main(quick=args.quick, progress=not args.no_progress)
    fkr = fk.main(quick=args.quick, progress=not args.no_progress)
    seconds = time.perf_counter() - t0
    m["loadavg_end"] = os.getloadavg()
    if _source_fingerprint() != m["source"]:
        m["source"] += " at the start; the sources changed during the run"

    body = tables(cal, fkr)
    section = (
        f"## Results{' (quick smoke run)' if args.quick else ''}\n\n{body}\n\n"
        f"{machine_block(m, command(), when, seconds)}"
    )
    print(section)
    problems = []
    if not cal["agree"]:
        problems.append("identification: the solutions disagree (see the per-session table)")
    if not fkr["agree"]:
        problems.append("FK: ours and roboticstoolbox disagree")
    for p in problems:
        console.print(f"[bold red]{p}")
    if args.write:
        write_doc(section)
        console.print(f"wrote {DOC.relative_to(ROOT)}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
