"""`multical serve` / `multical admin` through the library CLI's plugin hook."""

from __future__ import annotations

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
    engine = make_engine(url)
    with engine.connect() as conn:
        assert conn.scalar(select(User.role).where(User.username == "root")) == "admin"
        assert conn.scalar(select(Cell.name)) == "press-1"
        hashes = list(conn.scalars(select(GatewayToken.token_hash))) + list(
            conn.scalars(select(ApiToken.token_hash))
        )
    engine.dispose()
    assert len(hashes) == 2 and gateway not in hashes and api not in hashes


def test_production_without_a_secret_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MULTICAL_ENVIRONMENT", "production")
    monkeypatch.delenv("MULTICAL_SECRET_KEY", raising=False)
    with pytest.raises(SystemExit, match="MULTICAL_SECRET_KEY"):
        main(["serve", "--port", "0"])


class _Lines:
    def __init__(self, text: str) -> None:
        self.lines = text.splitlines(keepends=True)

    def readline(self) -> str:
        return self.lines.pop(0) if self.lines else ""
