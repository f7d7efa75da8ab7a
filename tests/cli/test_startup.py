"""CLI start-up: `multical --help` lists every command without importing it, and neither the
listing nor `multical calibrate` pulls in scipy.stats, matplotlib or the service (`app`);
`multical calibrate` not scipy.linalg either (the solver uses numpy.linalg), and it runs on one BLAS
thread.

Checked on sys.modules in a fresh interpreter, not on the time (bench/cli.py measures that).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from multical.cli.main import COMMANDS, build_parser

SESSION = Path(__file__).resolve().parents[1] / "data" / "examples" / "tx90-session.json"
HEAVY = ("scipy.stats", "matplotlib", "app")


def run_fresh(
    argv: list[str], env: dict[str, str] | None = None
) -> tuple[int, list[str], dict[str, str]]:
    """Exit code of ``multical ARGV`` run in a fresh interpreter (started with ``env``, default
    this one's), the modules it loaded and its environment at the end."""
    code = (
        "import json, os, sys\n"
        "from multical.cli.main import main\n"
        "try:\n"
        f"    rc = main({argv!r})\n"
        "except SystemExit as exc:\n"
        "    rc = exc.code\n"
        "print(json.dumps([rc, sorted(sys.modules), dict(os.environ)]))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
    )
    rc, modules, environ = json.loads(out.stdout.strip().splitlines()[-1])
    return int(rc or 0), modules, environ


def modules_after(argv: list[str]) -> tuple[int, list[str]]:
    """Exit code of ``multical ARGV`` run in a fresh interpreter, and the modules it loaded."""
    rc, modules, _ = run_fresh(argv)
    return rc, modules


def heavy(modules: list[str]) -> list[str]:
    return [m for m in modules if any(m == h or m.startswith(h + ".") for h in HEAVY)]


def test_help_imports_no_scipy_stats_matplotlib_or_app():
    rc, modules = modules_after(["--help"])
    assert rc == 0
    assert heavy(modules) == []
    # nor the commands' own modules: the listing comes from COMMANDS
    assert not {module for module, _ in COMMANDS.values()} & set(modules)


def test_calibrate_imports_no_scipy_stats_matplotlib_or_app(tmp_path):
    rc, modules = modules_after(["calibrate", str(SESSION), "-o", str(tmp_path / "r.json")])
    assert rc == 0
    assert (tmp_path / "r.json").exists()
    assert heavy(modules) == []
    # nor the scipy.linalg package (~0.3 s): its LAPACK wrapper is loaded alone
    assert "scipy.linalg" not in modules


def test_calibrate_runs_on_one_blas_thread_unless_told_otherwise(tmp_path):
    argv = ["calibrate", str(SESSION), "-o", str(tmp_path / "r.json")]
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    assert run_fresh(argv, env=env)[2]["OPENBLAS_NUM_THREADS"] == "1"
    assert (
        run_fresh(argv, env={**env, "OPENBLAS_NUM_THREADS": "2"})[2]["OPENBLAS_NUM_THREADS"] == "2"
    )
    # the listing and the other commands leave numpy's default
    assert "OPENBLAS_NUM_THREADS" not in run_fresh(["robot", "--help"], env=env)[2]


@pytest.mark.parametrize("module", sorted({module for module, _ in COMMANDS.values()}))
def test_the_listing_says_what_each_module_registers(module):
    """COMMANDS (what --help lists without importing) agrees with the modules' own parsers:
    the same command names, the same one-line help."""
    sub = argparse.ArgumentParser().add_subparsers()
    importlib.import_module(module).register(sub)
    registered = {a.dest: a.help for a in sub._choices_actions}
    listed = {name: help_text for name, (m, help_text) in COMMANDS.items() if m == module}
    assert registered == listed


def test_a_weighted_calibration_does_load_scipy_stats(tmp_path):
    """The check above is live: the chi-square test of a weighted fit imports scipy.stats."""
    rc, modules = modules_after(
        ["calibrate", str(SESSION), "--weighted", "-o", str(tmp_path / "r.json")]
    )
    assert rc == 0
    assert "scipy.stats" in modules


def test_a_listed_command_gets_its_modules_full_parser():
    """build_parser(name) registers that command from its module; the others stay stubs."""
    for name in COMMANDS:
        parser = build_parser(name)
        (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        own = sub.choices[name]
        assert len(own._actions) > 1, f"{name}: only the listing's stub"
        others = [c for n, c in sub.choices.items() if COMMANDS[n][0] != COMMANDS[name][0]]
        assert all(len(c._actions) == 1 for c in others)


def test_every_cli_module_with_commands_is_in_the_table():
    """A new multical/cli module with a register() must be listed in COMMANDS (otherwise its
    commands cannot be reached: build_parser imports only listed modules)."""
    folder = Path(__file__).resolve().parents[2] / "multical" / "cli"
    with_register = {
        f"multical.cli.{p.stem}" for p in folder.glob("*.py") if "\ndef register(" in p.read_text()
    }
    assert with_register == {module for module, _ in COMMANDS.values()}
