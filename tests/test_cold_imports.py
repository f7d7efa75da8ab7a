"""Every multical subpackage imports on its own in a fresh interpreter.

The package's public names are imported lazily (multical/__init__.py, multical/measurement/
__init__.py), so the order in which modules load depends on what a program imports first;
an import cycle between subpackages (robots -> measurement -> robots) then shows only for
some first imports. Each subpackage is imported first here, alone.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "multical"
SUBPACKAGES = sorted(
    p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists() and p.name != "__pycache__"
)


@pytest.mark.parametrize("name", SUBPACKAGES)
def test_subpackage_imports_first_and_alone(name):
    out = subprocess.run(
        [sys.executable, "-c", f"import multical.{name}"], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr.strip().splitlines()[-1]
