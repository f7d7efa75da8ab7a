"""The virtual cell's physics: readings, alignment, drift, bump and accuracy (no server)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from multical.cell import CellConfig, VirtualCell, drift_rates_per_s
from multical.kinematics.transforms import apply_T
from multical.measurement.errors import InputError
from multical.simulate.session import reach_datum

SD_MM = 0.003


def _targets_deg(cell: VirtualCell, position: int, k: int, seed: int = 5) -> np.ndarray:
    """k joint sets putting the *nominal* TCP on the datum of ``position`` (what the service
    plans with the nominal model and the true device pose)."""
    p = cell.physics
    datum_base = apply_T(p.T_base_W, p.fixture_W_mm[position - 1])
    q = reach_datum(p.robot, p.nominal_tcp_mdh, datum_base, k, np.random.default_rng(seed))
    return np.rad2deg(q)


def test_a_perfect_undrifted_cell_reads_zero_within_noise() -> None:
    cell = VirtualCell(CellConfig(seed=1, errors=np.zeros((6, 5)), sensor_sd_mm=SD_MM))
    for position in (1, 3, 5):
        for m in cell.measure_targets(_targets_deg(cell, position, 4), position, align=True):
            assert m.in_range and m.aligned
            assert np.all(np.abs(m.displacement_mm) < 6 * SD_MM)
            assert np.all(np.abs(m.open_loop_mm) < 6 * SD_MM)


def test_alignment_brings_an_uncalibrated_robot_onto_the_datum() -> None:
    cell = VirtualCell(CellConfig(seed=2, sensor_sd_mm=SD_MM))
    q = _targets_deg(cell, 2, 6)
    open_loop = cell.measure_targets(q, 2, align=False)
    aligned = cell.measure_targets(q, 2, align=True)
    assert max(np.abs(m.displacement_mm).max() for m in open_loop) > 0.2  # mm-level miss
    for m in aligned:
        assert m.converged and np.all(
            np.abs(m.displacement_mm) <= cell.physics.alignment.tolerance_mm
        )
        assert not np.allclose(m.joints_deg, q[0])  # the joints reached are recorded


def test_drift_grows_the_error_of_the_model_calibrated_at_the_start() -> None:
    cell = VirtualCell(
        CellConfig(
            seed=3, drift_deg_per_h={"theta2": 0.01, "theta3": -0.008}, drift_mm_per_h={"a2": 0.05}
        )
    )
    calibrated = cell.truth_at(0.0).rows  # a perfect calibration at t = 0
    errors = [cell.accuracy_mm(calibrated, t_s=h * 3600.0) for h in (0, 1, 4, 16)]
    assert errors[0].rms_mm < 1e-9
    rms = [e.rms_mm for e in errors]
    assert rms == sorted(rms) and rms[-1] > 10 * rms[1] / 2
    assert all(e.max_mm >= e.rms_mm for e in errors)
    # the truth itself is always exact, and the nominal model is mm off (the paper's ~2 mm)
    assert cell.accuracy_mm(cell.truth_at(16 * 3600.0).flange_mdh, 16 * 3600.0).rms_mm < 1e-9
    assert 0.5 < cell.accuracy_mm(cell.nominal_rows(), 0.0).rms_mm < 5.0


def test_a_bump_offsets_every_reading_by_the_bump() -> None:
    bump = (0.25, -0.1, 0.05)
    cfg: dict[str, Any] = {"seed": 4, "sensor_sd_mm": 0.0}
    plain = VirtualCell(CellConfig(**cfg))
    bumped = VirtualCell(CellConfig(**cfg, bump_at_s=100.0, bump_mm=bump))
    q = _targets_deg(plain, 1, 5)
    before = bumped.measure_targets(q[:2], 1, align=False)  # t = 0 and 6 s: before the bump
    bumped.t_s = plain.t_s = 100.0
    a = plain.measure_targets(q, 1, align=False)
    b = bumped.measure_targets(q, 1, align=False)
    for m_plain, m_bumped in zip(a, b, strict=True):
        assert np.allclose(m_bumped.displacement_mm - m_plain.displacement_mm, bump, atol=1e-12)
    for m, ref in zip(before, a[:2], strict=True):  # no drift: only the bump changes readings
        assert np.allclose(m.displacement_mm, ref.displacement_mm, atol=1e-12)
    assert bumped.truth_at().bumped and np.allclose(bumped.truth_at().bump_mm, bump)
    assert not bumped.truth_at(50.0).bumped
    # aligned after the bump: the loop follows the moved device, the joints absorb the bump
    aligned = bumped.measure_targets(q[:2], 1, align=True)
    assert all(m.converged for m in aligned)


def test_a_target_beside_the_device_reads_out_of_range() -> None:
    cell = VirtualCell(CellConfig(seed=5))
    q = _targets_deg(cell, 1, 1)[0]
    q[0] += 10.0  # 10 deg about axis 1: the ball is ~100 mm away
    m = cell.measure_targets(q, 1, align=True)[0]
    assert not m.in_range and not m.aligned and np.abs(m.open_loop_mm).max() > 15.0


def test_drift_names_and_units_are_checked() -> None:
    rate = drift_rates_per_s(6, {"a2": 3.6}, {"theta2": 36.0})
    assert rate[1, 2] == pytest.approx(0.001) and rate[1, 0] == pytest.approx(np.deg2rad(0.01))
    with pytest.raises(InputError, match="a2 is a length"):
        drift_rates_per_s(6, {}, {"a2": 0.1}, field_deg="--drift-deg-per-h")
    with pytest.raises(InputError, match="not an MDH parameter"):
        drift_rates_per_s(6, {"a9": 0.1}, {})


def test_calibrating_on_the_cells_aligned_readings_restores_accuracy() -> None:
    """What the recalibration workflow does with a drifted cell: 8 aligned readings per
    position, identified by the library: back under the 0.3 mm warning level."""
    from multical.identify.calibrate import calibrate
    from multical.measurement.session import Session

    cell = VirtualCell(CellConfig(seed=11, drift_deg_per_h={"theta2": 0.01, "theta3": 0.005}))
    cell.t_s = 36000.0  # 10 h of drift since the (perfect) calibration at t = 0
    p = cell.physics
    assert cell.accuracy_mm(cell.truth_at(0.0).rows).rms_mm > 0.5
    pos, q, d = [], [], []
    for j in range(5):
        for m in cell.measure_targets(_targets_deg(cell, j + 1, 8, seed=j), j + 1, align=True):
            pos.append(j)
            q.append(np.deg2rad(m.joints_deg))
            d.append(m.displacement_mm)
    session = Session(p.robot, p.rod, p.fixture_W_mm, np.array(pos), np.array(q), np.array(d))
    result = calibrate(session)
    assert cell.accuracy_mm(result.robot.mdh_rows()).rms_mm < 0.3
