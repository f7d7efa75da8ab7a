"""Benchmark: CLI start-up, ``multical --help`` and ``multical calibrate`` on the example session,
against today's code in the same run.

Today's code is the tree at ``baseline.BASELINE_COMMIT`` (``multical/`` and ``app/``, from the
git object store, ``git archive``) extracted into a temporary directory, run with the same
interpreter and virtualenv from that directory (``python -m multical.cli`` puts it first on
``sys.path``, ahead of the editable install; checked before timing). Each round runs the four
commands as fresh processes in a shuffled order; wall time per process (what a user waits)
and its CPU time (user + sys, less sensitive to a busy machine) are recorded; ratios are
taken per round. Same answer: every line of today's calibrate report is in ours, in order
(ours adds lines since: the errors the structure leaves out).

The children run with the caller's environment less ``PYTHONDONTWRITEBYTECODE`` (set on the
machine these numbers come from), so that the warm-up writes both trees' ``.pyc`` files as any
normal install has them; ``--no-bytecode`` keeps it (every run compiles every module).

Goals: ``--help`` < 0.3 s, ``calibrate`` < 0.5 s.

Run: ``.venv/bin/python bench/cli.py [--rounds N]``.
"""

from __future__ import annotations

import argparse
import atexit
import io
import os
import resource
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from _harness import fmt_ratio
from baseline import BASELINE_COMMIT, REPO, archive

SESSION = REPO / "tests" / "data" / "examples" / "tx90-session.json"
COMMANDS = {"help": ["--help"], "calibrate": ["calibrate", str(SESSION)]}
ROUNDS = 15
TARGET_S = {"help": 0.3, "calibrate": 0.5}


def today_tree() -> Path:
    """``multical/`` and ``app/`` at the baseline commit in a temporary directory."""
    root = Path(tempfile.mkdtemp(prefix="multical-cli-baseline-"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    for part in ("multical", "app"):
        with tarfile.open(fileobj=io.BytesIO(archive(BASELINE_COMMIT, part)), mode="r:") as tar:
            tar.extractall(root, filter="data")
    return root


ENV = {**os.environ, "PYTHONPATH": ""}
ENV.pop("PYTHONDONTWRITEBYTECODE", None)


def run(cwd: Path, args: list[str]) -> tuple[float, float, str]:
    """Wall seconds, CPU seconds (user + sys) and stdout of ``python -m multical.cli ARGS``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-m", "multical.cli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        env=ENV,
        check=True,
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, out.stdout


def which_multical(cwd: Path) -> Path:
    code = "import multical; print(multical.__file__)"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, check=True
    )
    return Path(out.stdout.strip()).resolve()


def added_lines(today: str, ours: str) -> int | None:
    """How many lines ``ours`` adds to ``today`` if today's lines are all in it in order
    (a subsequence), else None."""
    mine = iter(ours.splitlines())
    theirs = today.splitlines()
    if not all(any(line == m for m in mine) for line in theirs):
        return None
    return len(ours.splitlines()) - len(theirs)


def main(rounds: int = ROUNDS) -> dict[str, Any]:
    today = today_tree()
    trees = {"ours": REPO, "today": today}
    assert which_multical(today).is_relative_to(today), "today's run would not use today's code"
    assert which_multical(REPO).is_relative_to(REPO)
    names = [(tree, cmd) for tree in trees for cmd in COMMANDS]
    wall = {n: np.empty(rounds) for n in names}
    cpu = {n: np.empty(rounds) for n in names}
    outputs: dict[tuple[str, str], str] = {}
    for tree, cmd in names:  # warm-up: the file system cache and .pyc files
        run(trees[tree], COMMANDS[cmd])
    rng = np.random.default_rng(15)
    for i in range(rounds):
        for j in rng.permutation(len(names)):
            tree, cmd = names[j]
            wall[names[j]][i], cpu[names[j]][i], outputs[names[j]] = run(trees[tree], COMMANDS[cmd])

    def ratio(d: dict[tuple[str, str], np.ndarray], cmd: str) -> dict[str, float]:
        r = d[("today", cmd)] / d[("ours", cmd)]
        p10, p50, p90 = np.percentile(r, [10, 50, 90])
        return {"median": float(p50), "p10": float(p10), "p90": float(p90)}

    return {
        "rounds": rounds,
        "baseline_commit": BASELINE_COMMIT,
        "wall_s": {f"{t}/{c}": float(np.median(wall[(t, c)])) for t, c in names},
        "cpu_s": {f"{t}/{c}": float(np.median(cpu[(t, c)])) for t, c in names},
        "wall_ratio": {c: ratio(wall, c) for c in COMMANDS},
        "cpu_ratio": {c: ratio(cpu, c) for c in COMMANDS},
        "same_calibrate_output": added_lines(
            outputs[("today", "calibrate")], outputs[("ours", "calibrate")]
        ),
        "loadavg": os.getloadavg(),
        "bytecode": "PYTHONDONTWRITEBYTECODE" not in ENV,
        "targets_s": TARGET_S,
    }


def print_report(res: dict[str, Any]) -> None:
    print(
        f"CLI start-up, {res['rounds']} interleaved rounds, today = {res['baseline_commit'][:9]}"
        f" (load average at the end {res['loadavg'][0]:.1f}; .pyc files "
        f"{'written and used' if res['bytecode'] else 'not written'})"
    )
    for key in res["wall_s"]:
        print(f"  {key:16s} wall {res['wall_s'][key]:6.3f} s   cpu {res['cpu_s'][key]:6.3f} s")
    for cmd in COMMANDS:
        print(
            f"  {cmd}: today / ours, wall {fmt_ratio(res['wall_ratio'][cmd])}, "
            f"cpu {fmt_ratio(res['cpu_ratio'][cmd])} (goal < {res['targets_s'][cmd]} s)"
        )
    added = res["same_calibrate_output"]
    print(
        "  calibrate prints today's report: "
        + ("no" if added is None else f"yes, every line, in order (and {added} more)")
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=ROUNDS)
    ap.add_argument("--no-bytecode", action="store_true", help="PYTHONDONTWRITEBYTECODE=1")
    cli = ap.parse_args()
    if cli.no_bytecode:
        ENV["PYTHONDONTWRITEBYTECODE"] = "1"
    print_report(main(cli.rounds))
