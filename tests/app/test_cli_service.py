"""`multical serve` / `multical admin` through the library CLI's plugin hook."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from sqlalchemy import select

from app.db import make_engine
from app.models import ApiToken, Cell, GatewayToken, User
from multical.cli.main import main


def _loads_app(command: str) -> bool:
    code = (
        "import sys; from multical.cli.main import build_parser; "
        f"build_parser({command!r}); print(any(m.split('.')[0] == 'app' for m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return out.stdout.strip() == "True"


def test_plugins_load_only_for_commands_the_library_does_not_know() -> None:
    assert not _loads_app("calibrate")
    assert _loads_app("serve")


def test_admin_commands_bootstrap_a_database(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    url = f"sqlite:///{tmp_path / 'admin.sqlite3'}"
    monkeypatch.setenv("MULTICAL_DATABASE_URL", url)
    assert main(["admin", "migrate"]) == 0
    monkeypatch.setattr(sys, "stdin", _Lines("a-long-password\n"))
    assert main(["admin", "create-user", "root", "--role", "admin", "--password-stdin"]) == 0
    monkeypatch.setattr(sys, "stdin", _Lines("short\n"))
    assert main(["admin", "create-user", "x", "--password-stdin"]) == 2
    assert main(["admin", "create-cell", "press-1"]) == 0
    assert main(["admin", "create-cell", "press-1"]) == 2
    capsys.readouterr()
    assert main(["admin", "create-token", "--cell", "press-1"]) == 0
    gateway = capsys.readouterr().out.strip()
    assert main(["admin", "create-token", "--user", "root"]) == 0
    api = capsys.readouterr().out.strip()
    assert gateway.startswith("mcg_") and api.startswith("mco_")
    assert main(["admin", "create-token", "--user", "nobody"]) == 2
    # an offline-programming tool's token from the command line; a viewer cannot have one
    assert main(["admin", "create-token", "--user", "root", "--scope", "programming"]) == 0
    capsys.readouterr()
    monkeypatch.setattr(sys, "stdin", _Lines("another-long-password\n"))
    assert main(["admin", "create-user", "v", "--role", "viewer", "--password-stdin"]) == 0
    capsys.readouterr()
    assert main(["admin", "create-token", "--user", "v", "--scope", "programming"]) == 2
    assert "--scope: a programming token acts with the operator role" in capsys.readouterr().err
    assert main(["admin", "create-token", "--cell", "press-1", "--scope", "full"]) == 2
    assert "--scope: a gateway token has no scope" in capsys.readouterr().err
    engine = make_engine(url)
    with engine.connect() as conn:
        assert conn.scalar(select(User.role).where(User.username == "root")) == "admin"
        assert conn.scalar(select(Cell.name)) == "press-1"
        hashes = list(conn.scalars(select(GatewayToken.token_hash))) + list(
            conn.scalars(select(ApiToken.token_hash))
        )
        scopes = sorted(conn.scalars(select(ApiToken.scope)))
    engine.dispose()
    assert len(hashes) == 3 and gateway not in hashes and api not in hashes
    assert scopes == ["full", "programming"]


def test_production_without_a_secret_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MULTICAL_ENVIRONMENT", "production")
    monkeypatch.delenv("MULTICAL_SECRET_KEY", raising=False)
    with pytest.raises(SystemExit, match="MULTICAL_SECRET_KEY"):
        main(["serve", "--port", "0"])


def test_production_with_a_tests_wall_clock_is_refused(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    # the wall clock moves login sessions' and tokens' expiry: a test's setting only
    monkeypatch.setenv("MULTICAL_ENVIRONMENT", "production")
    monkeypatch.setenv("MULTICAL_SECRET_KEY", "a-production-secret-of-length")
    monkeypatch.setenv("MULTICAL_WALL_CLOCK_FILE", str(tmp_path / "wall.json"))
    with pytest.raises(SystemExit, match="MULTICAL_WALL_CLOCK_FILE: a test's setting"):
        main(["serve", "--port", "0"])


class _Lines:
    def __init__(self, text: str) -> None:
        self.lines = text.splitlines(keepends=True)

    def readline(self) -> str:
        return self.lines.pop(0) if self.lines else ""


def _viewer(tmp_path: Path, **env: str) -> subprocess.Popen[str]:
    """``multical viewer`` on its own, on a fresh SQLite file, with only ``env`` of ours."""
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MULTICAL_")}
    clean |= {"MULTICAL_DATABASE_URL": f"sqlite:///{tmp_path / 'viewer.sqlite3'}", **env}
    return subprocess.Popen(
        [sys.executable, "-m", "multical.cli", "viewer", "--port", "0"],
        env=clean, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip


def _listening(proc: subprocess.Popen[str]) -> str:
    """What the viewer printed up to its "listening" line (or all of it, when it stopped)."""
    assert proc.stdout is not None
    seen = ""
    for line in proc.stdout:
        seen += line
        if "multical: viewer on " in line:
            break
    return seen


@pytest.mark.parametrize("environment", [None, "test", "production"])
def test_a_standalone_viewer_refuses_a_key_anyone_can_compute(
    tmp_path: Path, environment: str | None
) -> None:
    """With no secret of its own and the development secret key (outside an environment set
    to development), the viewer's key is the published HMAC of a published string: refused
    before it listens, the error naming the settings that fix it."""
    env = {} if environment is None else {"MULTICAL_ENVIRONMENT": environment}
    proc = _viewer(tmp_path, **env)
    out = _listening(proc)  # to its end (refused) or to the line saying it listens
    proc.terminate()
    proc.communicate(timeout=60)
    assert proc.returncode not in (0, -15), out
    assert "multical: viewer on" not in out, out
    if environment is None:  # the default environment: the viewer's own refusal
        assert "development MULTICAL_SECRET_KEY" in out, out
        assert "MULTICAL_VIEWER_SECRET" in out and "MULTICAL_ENVIRONMENT=development" in out
    else:  # test / production: the settings refuse the development secret already
        assert "MULTICAL_SECRET_KEY" in out, out


@pytest.mark.parametrize(
    "env",
    [
        {"MULTICAL_ENVIRONMENT": "development"},  # said in so many words
        {"MULTICAL_VIEWER_SECRET": "a-viewer-key-of-this-test-0123456789"},
        {"MULTICAL_SECRET_KEY": "a-secret-key-of-this-test-0123456789"},
    ],
)
def test_a_standalone_viewer_starts_with_a_key_of_its_own(
    tmp_path: Path, env: dict[str, str]
) -> None:
    proc = _viewer(tmp_path, **env)
    try:
        line = _listening(proc)
        assert "viewer on http://127.0.0.1:" in line, line + (
            proc.stdout.read() if proc.stdout else ""
        )
    finally:
        proc.terminate()
        proc.communicate(timeout=60)
