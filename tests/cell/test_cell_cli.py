"""``multical cell``: bad arguments exit 2 with one line naming the option and the fix."""

from __future__ import annotations

import pytest

from multical.cli.main import main

BASE = ["cell", "--url", "http://127.0.0.1:9", "--token", "mcg_x"]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--time-scale", "0"], "--time-scale: is 0.0; give a number > 0"),
        (["--bump-mm", "1,2", "--bump-at-s", "5"], "--bump-mm: '1,2': expected X,Y,Z"),
        (["--bump-mm", "1,2,3"], "--bump-at-s: give --bump-at-s S and --bump-mm X,Y,Z together"),
        (["--drift-deg-per-h", "a2=0.1"], "--drift-deg-per-h: a2 is a length"),
        (["--drift-mm-per-h", "a2"], "--drift-mm-per-h: 'a2': expected NAME=RATE"),
        (["--noise-mm", "-1"], "--noise-mm: is -1.0; give a number >= 0"),
        (["--batch-size", "0"], "--batch-size: is 0; give 1 or more"),
    ],
)
def test_bad_options_name_the_option(
    extra: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([*BASE, *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"multical: error: {message}") and "\n" not in err


def test_url_and_token_are_required(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("MULTICAL_GATEWAY_TOKEN", raising=False)
    assert main(["cell", "--url", "http://127.0.0.1:9"]) == 2
    assert "--token: give the cell's gateway token" in capsys.readouterr().err
    assert main(["cell", "--url", "server:8000", "--token", "t"]) == 2
    assert "--url: 'server:8000'" in capsys.readouterr().err
