"""Run every benchmark against its baseline and print a markdown table.

    .venv/bin/python bench/run.py            # what `make bench` runs; writes nothing
    .venv/bin/python bench/run.py --write    # also records the results in docs/benchmarks.md
    .venv/bin/python bench/run.py --quick    # short smoke run (fewer sessions and rounds)

Run from the repository root. A full run takes well under two minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import ctypes
import datetime as dt
import glob
import hashlib
import os
import platform
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import calibrate
import fk
import numpy as np
import scipy
from _harness import console

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "benchmarks.md"
BEGIN = "<!-- BEGIN bench/run.py --write: everything up to END is regenerated -->"
END = "<!-- END bench/run.py -->"

INTRO = """# Benchmarks

Each benchmark times our code against a baseline measured side by side in the same run: the
machines are shared and noisy, so only ratios taken within one run mean anything. Every round
runs every contender on every case back to back, in a shuffled order, with the garbage
collector off; a contender's time for a round is its mean over the cases, times are the
medians over rounds, and a speed-up is the median (with the 10th-90th percentile) of the
per-round ratios baseline / ours. One untimed warm-up round comes first. Every benchmark
also checks that both sides give the same answer.

- `bench/calibrate.py`: the 40-configuration Staubli TX90 identification (5 mounting
  positions x 8 readings, 3 um sensor noise, 10 seeds): `multical.calibrate(session)` against
  a textbook `scipy.optimize.least_squares` solution of Eq. 10 over the 21 default MDH errors
  and the 6D device pose (rotation vector + translation), numeric Jacobian (`2-point`),
  methods `trf` (SciPy's default) and `lm`, residual on the library's `fk_tcp`, started from
  e = 0 and the Kabsch pose like ours, `ftol = xtol = gtol = 1e-12`. Same answer: TCP
  predictions over 100 whole-workspace configurations agree to < 1e-6 mm and the parameters
  to < 1e-7 (mm, rad).
- `bench/fk.py`: batch FK of 100 000 random TX90 configurations (rod folded in):
  `fk_pose` (n, 4, 4) and `fk_tcp` (n, 3) against roboticstoolbox-python `ETS.eval(q)` of the
  same MDH chain; results agree to 1e-9.

`make bench` prints the tables without writing anything; the section below was written by
the command it names. Nothing in the tests asserts a timing.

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


def _openblas_core() -> str | None:
    """The kernel set OpenBLAS picked at load time (its DYNAMIC_ARCH choice), if we can ask."""
    libdir = Path(np.__file__).resolve().parent.parent / "numpy.libs"
    for path in glob.glob(str(libdir / "libscipy_openblas*.so")):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for sym in (
            "scipy_openblas_get_corename64_",
            "scipy_openblas_get_corename",
            "openblas_get_corename",
        ):
            fn = getattr(lib, sym, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                return fn().decode()
    return None


def _source_fingerprint() -> str:
    """sha256 of the library's sources (the benchmarked code), without asking git."""
    h = hashlib.sha256()
    for path in sorted((ROOT / "multical").rglob("*.py")):
        h.update(str(path.relative_to(ROOT)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:12]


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
        "openblas_core": _openblas_core(),
        "threads_env": {
            k: os.environ[k] for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS") if k in os.environ
        },
        "loadavg": os.getloadavg(),
        "source": _source_fingerprint(),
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
    t = cal["targets"]
    lines = [
        "| benchmark | ours | baseline | speed-up, median (p10-p90) | target | same answer |",
        "| --- | ---: | ---: | ---: | --- | --- |",
    ]
    for m in ("trf", "lm"):
        lines.append(
            f"| TX90 identification, {cal['readings']} readings: `calibrate` vs "
            f"`least_squares` {m} | {_ms(c_ms['ours'])} | {_ms(c_ms[m])} | "
            f"{_ratio(cal['speedup'][m])} | >= {t['speedup']:g}x, ours <= {t['ours_ms']:g} ms | "
            f"{_yes(all(c[m]['agree'] for c in cal['checks']))} "
            f"(dTCP <= {cal['max_pred_diff_mm'][m]:.0e} mm, dx <= {cal['max_param_diff'][m]:.0e}) |"
        )
    d = fkr["max_diff"]
    for ours, base, what in (("fk_pose", "rtb", "poses"), ("fk_tcp", "rtb_tcp", "positions")):
        diff = max(d["position_mm"], d["rotation"]) if ours == "fk_pose" else d["fk_tcp_mm"]
        lines.append(
            f"| FK, {fkr['n_configs']:,} configurations ({what}): `{ours}` vs `ETS.eval` | "
            f"{_ms(f_ms[ours])} | {_ms(f_ms[base])} | {_ratio(fkr['speedup'][ours])} | "
            f">= {fkr['targets']['speedup']:g}x | {_yes(diff < fk.AGREE_TOL)} (<= {diff:.0e}) |"
        )
    lines += [
        "",
        f"Identification: {cal['sessions']} sessions (seeds {cal['seeds'][0]}-{cal['seeds'][-1]}), "
        f"{cal['unknowns']} unknowns, {cal['rounds']} rounds; FK: {fkr['rounds']} rounds. "
        "Times are per solve (identification) or per batch (FK).",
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
            f"{'-' if np.isnan(cal['median_njev'][m]) else format(cal['median_njev'][m], 'g')} "
            "numeric (27 calls each) |"
        )
    lines += [
        "",
        "Same answer per session (max |TCP difference| over 100 workspace configurations; max",
        "|parameter difference|; the cost 0.5 |r|^2 of each solution by the baseline's residual):",
        "",
        "| seed | trf dTCP (mm) | trf dx | lm dTCP (mm) | lm dx | cost ours | cost trf | cost lm "
        "| calls trf / lm | ours iterations |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for c in cal["checks"]:
        tr, lm = c["trf"], c["lm"]
        lines.append(
            f"| {c['seed']} | {tr['pred_diff_mm']:.1e} | {tr['param_diff']:.1e} | "
            f"{lm['pred_diff_mm']:.1e} | {lm['param_diff']:.1e} | {tr['cost_ours']:.12e} | "
            f"{tr['cost_baseline']:.12e} | {lm['cost_baseline']:.12e} | "
            f"{tr['residual_calls']} / {lm['residual_calls']} | {c['ours_iterations']} |"
        )
    start = cal["max_start_diff"]
    lines += [
        "",
        f"Ours converged on every session: {_yes(cal['ours_all_success'])}. Both solvers start "
        "from the same Kabsch pose"
        + (f" (max |T0 difference| {start:.0e})." if start is not None else ".")
        + " Costs that differ by ~1e-11 relative are at the cost's round-off floor (the "
        "residuals, ~3 um, are differences of ~1 m coordinates): the same optimum.",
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


def machine_block(m: dict[str, Any], cmd: str, when: str, seconds: float) -> str:
    core = m["openblas_coretype_env"]
    return "\n".join(
        [
            f"- date: {when}",
            f"- command (from the repository root): `{cmd}` ({seconds:.0f} s)",
            f"- machine: {m['nproc']} CPUs (nproc), {m['cpu']}; load average at start "
            + ", ".join(f"{x:.2f}" for x in m["loadavg"]),
            f"- Python {m['python']}, numpy {m['numpy']}, scipy {m['scipy']}, "
            f"roboticstoolbox-python {m['roboticstoolbox']}",
            f"- OPENBLAS_CORETYPE: {'set to ' + repr(core) if core is not None else 'not set'}"
            + (f" (OpenBLAS runs its {m['openblas_core']} kernels)" if m["openblas_core"] else "")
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
