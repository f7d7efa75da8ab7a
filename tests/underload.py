"""Run a command with a CPU hog on every core: ``python tests/underload.py -- pytest ...``.

The tests wait on states (clocks they advance, polling with generous deadlines), never on the
machine's speed; this is how to show it (``make test-under-load``). The hog is ``stress-ng``
when it is installed, else one busy-looping Python process per core; it is ended with the
command, and the command's exit status is returned.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time

BUSY_LOOP = "while True:\n    pass\n"


def start_hogs(n: int) -> list[subprocess.Popen[bytes]]:
    stress = shutil.which("stress-ng")
    if stress is not None:
        return [subprocess.Popen([stress, "--cpu", str(n), "--quiet"])]
    return [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(n)]


def stop_hogs(hogs: list[subprocess.Popen[bytes]]) -> None:
    for h in hogs:
        h.terminate()
    for h in hogs:
        try:
            h.wait(timeout=10)
        except subprocess.TimeoutExpired:
            h.kill()
            h.wait()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cores", type=int, default=os.cpu_count() or 1, help="hogs (default: all)")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- then the command to run")
    args = ap.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        ap.error("give the command to run after --")
    hogs = start_hogs(args.cores)
    kind = "stress-ng" if shutil.which("stress-ng") else "busy loops"
    print(f"underload: {args.cores} CPU hog(s) ({kind}) while running {' '.join(command)}")
    t0 = time.monotonic()
    try:
        rc = subprocess.call(command)
    finally:
        stop_hogs(hogs)
    print(f"underload: exit {rc} after {time.monotonic() - t0:.0f} s with every core busy")
    return rc


if __name__ == "__main__":
    sys.exit(main())
