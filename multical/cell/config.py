"""What a virtual cell is: its true robot and device, its cycle, and how it posts.

:class:`CellConfig` is validated on construction (errors name the field); :func:`physics_of`
builds the truth it describes (:class:`~multical.cell.physics.CellPhysics`). Shared by the
REST virtual cell (:mod:`multical.cell.virtual`) and the OPC UA PLC simulator
(:mod:`multical.gateway.simulator`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from multical.cell.physics import CellPhysics, drift_rates_per_s
from multical.measurement.errors import InputError
from multical.measurement.session import SENSOR_HALF_RANGE_MM
from multical.robots.errors import RobotError
from multical.robots.files import load_robot
from multical.robots.model import Robot
from multical.robots.rod import Rod
from multical.simulate.session import PAPER_FIXTURE_W_MM, default_T_base_W

Array = NDArray[np.float64]
AlignPolicy = Literal["calibration", "always", "never"]
FIXTURE_W_MM = PAPER_FIXTURE_W_MM
"""The cell's default fixture table: the paper's Table 1 (datums in W, mm)."""


@dataclass(frozen=True)
class CellConfig:
    """A virtual cell. Times are simulated seconds unless named ``_wall_``.

    seed : the true errors (when ``errors`` is None) and the noise; robot : a preset name or
        alias (``ur5e``, ``kr16``) or a robot file / URDF path (``multical robot import``);
    errors : (N, 5) true TCP-model errors (mm, rad), None for seeded ``random_errors``, zeros
        for a perfect robot; T_base_W : (4, 4) true device pose (None: the TX90's default
        placement, scaled to the robot's reach for other robots,
        :func:`multical.planning.plan.default_fixture_pose`); fixture_W_mm : (p, 3) true
        datums (default Table 1); rod : the measuring rod;
    sensor_sd_mm : reading noise; sensor_half_range_mm : readings beyond fail the job;
    time_scale : simulated seconds per wall second; production_s, intermission_s : the cycle;
    target_s : time per target (move, align, read); poll_s : between next-job polls;
    heartbeat_wall_s : between heartbeats, wall seconds;
    drift_mm_per_h / drift_deg_per_h : linear drift of MDH parameters by name (``a2``,
        ``theta2``), mm or deg per simulated hour;
    bump_at_s, bump_mm : from then on every reading is offset by bump_mm (W), the device
        having moved by -bump_mm;
    align : which jobs are aligned on the sensors (module doc); batch_size : readings per post
        (None: one batch per job); state_file : JSON progress after each job; journal_file :
        the batch record (JSON lines) kept across restarts, None: in memory.
    """

    seed: int = 0
    robot: str = "staubli_tx90"
    errors: Array | None = None
    T_base_W: Array = None  # type: ignore[assignment]  # resolved for the robot on construction
    fixture_W_mm: Array = field(default_factory=lambda: FIXTURE_W_MM.copy())
    rod: Rod = field(default_factory=lambda: Rod(125.0, 500.0, 90.0))
    sensor_sd_mm: float = 0.003
    sensor_half_range_mm: float = SENSOR_HALF_RANGE_MM
    time_scale: float = 60.0
    production_s: float = 1800.0
    intermission_s: float = 300.0
    target_s: float = 6.0
    poll_s: float = 15.0
    heartbeat_wall_s: float = 5.0
    drift_mm_per_h: dict[str, float] = field(default_factory=dict)
    drift_deg_per_h: dict[str, float] = field(default_factory=dict)
    bump_at_s: float | None = None
    bump_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    align: AlignPolicy = "calibration"
    batch_size: int | None = None
    state_file: str | Path | None = None
    journal_file: str | Path | None = None

    def __post_init__(self) -> None:
        positive = {
            "time_scale": self.time_scale,
            "intermission_s": self.intermission_s,
            "poll_s": self.poll_s,
            "heartbeat_wall_s": self.heartbeat_wall_s,
        }
        for name, v in positive.items():
            if not (np.isfinite(v) and v > 0):
                raise InputError(name, f"is {v}; give a number > 0")
        for name, v in {
            "production_s": self.production_s,
            "target_s": self.target_s,
            "sensor_sd_mm": self.sensor_sd_mm,
        }.items():
            if not (np.isfinite(v) and v >= 0):
                raise InputError(name, f"is {v}; give a number >= 0")
        if self.bump_at_s is not None and not (np.isfinite(self.bump_at_s) and self.bump_at_s >= 0):
            raise InputError("bump_at_s", f"is {self.bump_at_s}; give a simulated time >= 0 s")
        if len(self.bump_mm) != 3 or not np.all(np.isfinite(self.bump_mm)):
            raise InputError("bump_mm", f"is {self.bump_mm}; give 3 finite numbers (W, mm)")
        if self.batch_size is not None and self.batch_size < 1:
            raise InputError("batch_size", f"is {self.batch_size}; give 1 or more")
        if self.align not in ("calibration", "always", "never"):
            raise InputError("align", f"is {self.align!r}; use calibration, always or never")
        if np.asarray(self.fixture_W_mm).ndim != 2 or np.asarray(self.fixture_W_mm).shape[1] != 3:
            raise InputError("fixture_W_mm", "give (p, 3) datums in W, mm")
        robot = self.robot_model()
        if self.T_base_W is None:
            T = default_T_base_W() if robot.model == "staubli_tx90" else _fixture_for(robot)
            object.__setattr__(self, "T_base_W", T)
        T = np.asarray(self.T_base_W, dtype=float)
        if T.shape != (4, 4):
            raise InputError("T_base_W", f"has shape {T.shape}; give a (4, 4) transform, mm")
        object.__setattr__(self, "T_base_W", T)
        if self.errors is not None and np.shape(self.errors) != (robot.n_joints, 5):
            raise InputError(
                "errors", f"has shape {np.shape(self.errors)}; give ({robot.n_joints}, 5)"
            )
        drift_rates_per_s(robot.n_joints, self.drift_mm_per_h, self.drift_deg_per_h)

    def robot_model(self) -> Robot:
        """The nominal robot of ``robot`` (a preset or a robot file); InputError on 'robot'."""
        try:
            return load_robot(self.robot)
        except RobotError as exc:
            reason = exc.reason if exc.field == "robot" else str(exc)
            raise InputError("robot", reason) from None

    def aligns(self, kind: str) -> bool:
        """Whether a job of this kind is aligned on the sensors (``align``)."""
        return self.align == "always" or (self.align == "calibration" and kind == "calibration")


def _fixture_for(robot: Robot) -> Array:
    from multical.planning.plan import default_fixture_pose

    return default_fixture_pose(robot)


def physics_of(cfg: CellConfig) -> CellPhysics:
    """The truth ``cfg`` describes (robot, device, drift, bump, noise)."""
    robot = cfg.robot_model()
    return CellPhysics(
        robot,
        cfg.rod,
        errors=cfg.errors,
        T_base_W=cfg.T_base_W,
        fixture_W_mm=cfg.fixture_W_mm,
        drift_per_s=drift_rates_per_s(robot.n_joints, cfg.drift_mm_per_h, cfg.drift_deg_per_h),
        bump_at_s=cfg.bump_at_s,
        bump_mm=cfg.bump_mm,
        sensor_sd_mm=cfg.sensor_sd_mm,
        sensor_half_range_mm=cfg.sensor_half_range_mm,
        seed=cfg.seed,
    )
