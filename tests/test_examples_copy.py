"""The shipped copy of the example data equals the team's shared folder, when it is there."""

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = REPO_ROOT / "tests" / "data" / "examples"
SHARED_EXAMPLES = REPO_ROOT.parent / "shared" / "examples"


@pytest.mark.parametrize("name", ["tx90-session.json", "tx90-validation.csv"])
def test_shipped_examples_match_the_shared_folder(name):
    if not SHARED_EXAMPLES.is_dir():
        pytest.skip(f"{SHARED_EXAMPLES} is not present on this machine")
    assert (EXAMPLES / name).read_bytes() == (SHARED_EXAMPLES / name).read_bytes()
