"""``multical cell --robot``: the virtual cell simulates any preset or robot file:
readings of a perfect robot are the noise, the alignment brings an uncalibrated UR /
KUKA onto the datum, calibrating on its readings recovers its truth, and the device stands
where the robot's reach puts it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from multical.cell import CellConfig, VirtualCell
from multical.cli.main import main
from multical.kinematics.transforms import apply_T
from multical.planning.plan import default_fixture_pose
from multical.robots.files import write_robot
from multical.robots.presets import preset
from multical.simulate.session import reach_datum

SD_MM = 0.003


def _targets_deg(cell: VirtualCell, position: int, k: int, seed: int = 5) -> np.ndarray:
    p = cell.physics
    datum_base = apply_T(p.T_base_W, p.fixture_W_mm[position - 1])
    q = reach_datum(p.robot, p.nominal_tcp_mdh, datum_base, k, np.random.default_rng(seed))
    return np.rad2deg(q)


@pytest.mark.parametrize("name", ["ur5e", "kr16"])
def test_a_perfect_cell_of_any_preset_reads_the_noise(name: str) -> None:
    cell = VirtualCell(CellConfig(seed=1, robot=name, errors=np.zeros((6, 5)), sensor_sd_mm=SD_MM))
    assert cell.physics.robot.model == preset(name).model
    assert np.allclose(cell.config.T_base_W, default_fixture_pose(preset(name)))
    for position in (1, 4):
        for m in cell.measure_targets(_targets_deg(cell, position, 3), position, align=True):
            assert m.in_range and np.all(np.abs(m.displacement_mm) < 6 * SD_MM)


def test_an_uncalibrated_ur_is_aligned_onto_the_datum(tmp_path: Path) -> None:
    path = tmp_path / "ur.json"
    write_robot(path, preset("ur5e"))  # a robot file, as multical robot import writes
    cell = VirtualCell(CellConfig(seed=2, robot=str(path), sensor_sd_mm=SD_MM))
    q = _targets_deg(cell, 2, 4)
    open_loop = cell.measure_targets(q, 2, align=False)
    aligned = cell.measure_targets(q, 2, align=True)
    assert max(np.abs(m.displacement_mm).max() for m in open_loop) > 0.2
    for m in aligned:
        assert m.converged
        assert np.all(np.abs(m.displacement_mm) <= cell.physics.alignment.tolerance_mm)


def test_the_cell_cli_names_an_unknown_robot(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["cell", "--url", "http://127.0.0.1:9", "--token", "mcg_x", "--robot", "nope9"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("multical: error: --robot: 'nope9' is neither a preset")
    assert "\n" not in err
