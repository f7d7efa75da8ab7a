"""The MUKCa importer on the real files (docs/realdata.md): counts, units, the nominal metric,
the front-only calibration the docs report.

Read from ``$MULTICAL_REALDATA`` or ``../shared/realdata``; skipped, saying where it looked,
when the folder is absent.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from multical.cli.main import main
from multical.identify.constraint_selection import select_setting
from multical.identify.constraints import ball_in_base_mm, calibrate_constraints, mukca_spread_mm
from multical.io.mukca import import_mukca, placements_of
from multical.io.realdata import ImportError_, realdata_root
from multical.measurement.constraints import load_constraints

ROOT = realdata_root(Path(__file__).resolve().parents[2])
MUKCA = ROOT / "mukca_gen3lite_franzese2025"
pytestmark = pytest.mark.skipif(
    not MUKCA.is_dir(), reason=f"the MUKCa data set is not at {MUKCA} (set $MULTICAL_REALDATA)"
)
COUNTS = {"front": (33, 24), "front_rotated": (20, 20), "left": (20, 21), "right-high": (22, 21)}


def test_placements_and_counts_of_dinova_2() -> None:
    assert placements_of(MUKCA, "dinova_2") == sorted(COUNTS)
    session = import_mukca(MUKCA, "dinova_2")
    for j, name in enumerate(session.placements):
        rows = session.placement_index == j
        counts = tuple(int(np.sum(rows & (session.socket_index == k))) for k in (0, 1))
        assert counts == COUNTS[name], name
    np.testing.assert_array_equal(session.sockets_x_mm, [0.0, 50.0])
    # joints in rad: within half a turn (degrees would run past 100), and really moving
    assert np.abs(session.joints_rad).max() < np.pi
    assert np.abs(session.joints_rad).max() > 2.0
    np.testing.assert_allclose(np.linalg.norm(session.tool_frameN_mm), 180.197, atol=1e-3)


def test_nominal_metric_reproduces_the_published_row() -> None:
    session = import_mukca(MUKCA, "dinova_2", ["front", "left", "right-high"])
    got = []
    for name in session.placements:
        s = session.only([name])
        ball = ball_in_base_mm(s.robot.mdh, s.tool_frameN_mm, s.joints_rad)
        got.append(round(mukca_spread_mm(ball, s.socket_index), 2))
    assert got == [4.72, 7.48, 4.55]


def test_unknown_robot_id_and_placement_are_named() -> None:
    with pytest.raises(ImportError_, match="dinova_1"):
        import_mukca(MUKCA, "dinova_9")
    with pytest.raises(ImportError_, match="placements"):
        import_mukca(MUKCA, "dinova_2", ["back"])


def test_cli_writes_a_session_that_loads_back(tmp_path: Path) -> None:
    out = tmp_path / "gen3.json"
    rc = main(
        ["import", "mukca", str(MUKCA), "--robot-id", "dinova_2", "--placements", "front,left",
         "-o", str(out)]
    )  # fmt: skip
    assert rc == 0
    assert json.loads(out.read_text())["constraints"]["kind"] == "point-constraints"
    back = load_constraints(out)
    direct = import_mukca(MUKCA, "dinova_2", ["front", "left"])
    assert back.placements == ("front", "left")
    np.testing.assert_allclose(back.joints_rad, direct.joints_rad, atol=1e-12)
    ball_back = ball_in_base_mm(back.robot.mdh, back.tool_frameN_mm, back.joints_rad)
    ball = ball_in_base_mm(direct.robot.mdh, direct.tool_frameN_mm, direct.joints_rad)
    np.testing.assert_allclose(ball_back, ball, atol=1e-6)


def test_front_alone_meets_mukca_with_the_joint_space_choice() -> None:
    """docs/realdata.md: trained on front, the ridge chosen by joint-space CV over front's
    configurations meets MUKCa's 2.0 / 3.2 mm on left / right-high; the free fit does not."""
    every = import_mukca(MUKCA, "dinova_2", ["front", "left", "right-high"])
    front = every.only(["front"])
    settings: dict[str, dict[str, Any]] = {
        "plain": {},
        "huber": {"robust": "huber"},
        "ridge 10 mm": {"ridge_mm": 10.0},
        "ridge 5 mm": {"ridge_mm": 5.0},
    }
    sel = select_setting(front, settings, folds="joint-space")
    assert sel.chosen == "ridge 5 mm"

    def held_out(setting: dict[str, Any]) -> list[float]:
        res = calibrate_constraints(front, **setting)
        out = []
        for name in ("left", "right-high"):
            s = every.only([name])
            out.append(mukca_spread_mm(res.predict_base_mm(s.joints_rad), s.socket_index))
        return out

    left, right_high = held_out(settings[sel.chosen])
    assert left <= 2.0 and right_high <= 3.2
    assert held_out(settings["plain"])[1] > 5.0
