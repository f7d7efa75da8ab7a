"""A simulated cell: a TX90 with known errors, the device at its home position (W's datum)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from multical.monitoring import CheckModel, CheckReadings
from multical.robots.presets import staubli_tx90
from multical.robots.rod import Rod
from multical.simulate import PAPER_FIXTURE_W_MM, SimulationNoise, random_errors, simulate_session

HOME_W_MM = PAPER_FIXTURE_W_MM[:1]  # the home mounting: position 1, W's datum


@dataclass(frozen=True)
class Cell:
    errors: np.ndarray  # (N, 5) true TCP-model errors at the baseline, mm / rad
    q_rad: np.ndarray  # (k, N) check targets at the home datum
    model: CheckModel  # the calibrated model (here the truth at the baseline)
    baseline: CheckReadings

    def check(
        self, errors: np.ndarray | None = None, seed: int = 1, sensor_mm: float = 0.003
    ) -> CheckReadings:
        """A check of the same targets on a robot with these true errors (default: unchanged)."""
        s, _ = simulate_session(
            staubli_tx90(),
            Rod(125.0, 500.0, 90.0),
            errors=self.errors if errors is None else errors,
            configurations_rad=self.q_rad,
            position_index=np.zeros(len(self.q_rad), dtype=np.int64),
            fixture_W_mm=HOME_W_MM,
            noise=SimulationNoise(sensor_mm=sensor_mm),
            seed=seed,
        )
        return CheckReadings.of(np.rad2deg(s.joints_rad), s.displacement_mm, "readings")


def make_cell(k: int = 8, seed: int = 0) -> Cell:
    robot, rod = staubli_tx90(), Rod(125.0, 500.0, 90.0)
    e = random_errors(robot, rod, np.random.default_rng(seed))
    s, truth = simulate_session(
        robot, rod, errors=e, per_position=k, fixture_W_mm=HOME_W_MM, seed=seed + 1
    )
    baseline = CheckReadings.of(np.rad2deg(s.joints_rad), s.displacement_mm, "baseline")
    return Cell(e, s.joints_rad, CheckModel(truth.tcp_mdh, truth.T_base_W), baseline)


@pytest.fixture(scope="module")
def cell() -> Cell:
    return make_cell()


@pytest.fixture(scope="module")
def cell_factory():
    return make_cell
