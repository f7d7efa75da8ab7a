"""Today's library, loaded from the git object store at a pinned commit, for A/B benchmarks.

``load()`` extracts ``multical/`` at :data:`BASELINE_COMMIT` (``git archive``) into a temporary
directory as the package ``multical_baseline`` (its ``import multical...`` statements
rewritten to that name) and imports it beside the working tree's ``multical``, so one process
can time both, interleaved, on the same inputs.

Why the object store rather than a frozen copy in ``bench/``: the baseline is then byte for
byte the code of that commit, with its whole import closure (the solver's helpers in
``identify/``, ``kinematics/``, ``observability/`` that other work keeps changing), and there
is no second copy of the library in the tree to lint, type-check and keep from drifting. The
price: a checkout without that history (a shallow clone) cannot run these benchmarks; they
say so and stop.
"""

from __future__ import annotations

import atexit
import importlib
import io
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from types import ModuleType

BASELINE_COMMIT = "25326dea7b5650ce20b0fe151f6e45a9f3ea5c8d"
"""main before the core speed-ups (FK, solver) and the start-up work."""
BASELINE_PACKAGE = "multical_baseline"
REPO = Path(__file__).resolve().parent.parent

_IMPORT = re.compile(r"^(\s*)(from|import)(\s+)multical\b", re.MULTILINE)
_loaded: dict[str, ModuleType] = {}


def archive(commit: str, path: str) -> bytes:
    try:
        return subprocess.run(
            ["git", "-C", str(REPO), "archive", "--format=tar", commit, path],
            check=True,
            capture_output=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        raise SystemExit(
            f"bench/baseline.py: cannot read commit {commit[:12]} from the git object store "
            f"of {REPO} ({exc}); the A/B benchmarks need the repository's history "
            "(not a shallow clone): run `git fetch --unshallow`"
        ) from exc


def package_name(commit: str) -> str:
    """``multical_baseline`` for the pinned commit, ``multical_at_<commit>`` for another one
    (``load(commit=...)``: several trees side by side in one process)."""
    return BASELINE_PACKAGE if commit == BASELINE_COMMIT else f"multical_at_{commit[:12]}"


def extract(commit: str = BASELINE_COMMIT) -> Path:
    """Directory holding the package :func:`package_name` (``multical/`` at ``commit``)."""
    root = Path(tempfile.mkdtemp(prefix="multical-baseline-"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    with tarfile.open(fileobj=io.BytesIO(archive(commit, "multical")), mode="r:") as tar:
        tar.extractall(root, filter="data")
    name = package_name(commit)
    pkg = root / name
    (root / "multical").rename(pkg)
    for f in pkg.rglob("*.py"):
        text = f.read_text()
        f.write_text(_IMPORT.sub(rf"\1\2\3{name}", text))
    return root


def load(module: str = "", commit: str = BASELINE_COMMIT) -> ModuleType:
    """Import ``multical_baseline[.module]``: ``load("kinematics.mdh")`` is today's
    ``multical.kinematics.mdh`` at ``commit`` (another commit: its own package name). A
    commit's optional C kernel (``multical/_kernel.c``) is not built: it runs its numpy path."""
    if commit not in _loaded:
        root = extract(commit)
        sys.path.insert(0, str(root))
        _loaded[commit] = importlib.import_module(package_name(commit))
    name = package_name(commit) + (f".{module}" if module else "")
    return importlib.import_module(name)
