"""What the virtual cell's robot and device really do: the truth over simulated time.

The true robot is the preset's nominal TCP model (rod folded in) plus seeded MDH errors
(:func:`multical.simulate.session.random_errors`) plus a drift that grows linearly with
simulated time (joint-zero and thermal drift, per parameter). The device sits at the true
pose ``T_base_W``; mounting position j's datum is ``P_j`` of the fixture table (W, mm). A
bump at ``bump_at_s`` moves the device by ``-bump_mm`` (W): from then on every reading taken
at the same joints is offset by ``+bump_mm``, which is what a check sees as a device
translation (``multical.monitoring.check``).

A reading: the true ball centre in W minus the datum (of the device as it sits now), plus
Gaussian sensor noise. With alignment (:func:`multical.simulate.alignment.align_to_datum`)
the robot first corrects on the sensors until the readings are within the loop's tolerance,
and the joints recorded are the ones reached.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from multical.identify.parameters import is_angle
from multical.kinematics.mdh import fk_tcp, mdh_from_rows, mdh_to_rows, parameter_names
from multical.kinematics.transforms import apply_T, inv_T
from multical.measurement.errors import InputError
from multical.robots.model import Robot
from multical.robots.rod import Rod
from multical.simulate.alignment import Alignment, align_to_datum
from multical.simulate.robot import VirtualRobot
from multical.simulate.session import random_errors, workspace_configurations

Array = NDArray[np.float64]

ACCURACY_SEED = 20231
"""Seed of the fixed workspace configurations :meth:`CellPhysics.accuracy_mm` scores on."""
ACCURACY_COUNT = 100
"""Number of those configurations (the paper's validation set has 100)."""
SECONDS_PER_HOUR = 3600.0


def drift_rates_per_s(
    n_links: int,
    mm_per_h: dict[str, float],
    deg_per_h: dict[str, float],
    field_mm: str = "drift_mm_per_h",
    field_deg: str = "drift_deg_per_h",
) -> Array:
    """(N, 5) drift of the MDH table per simulated second (mm/s, rad/s) from rates per hour.

    mm_per_h : length parameters (``a2``, ``d4`` ...) in mm per hour; deg_per_h : angles
    (``theta2``, ``alpha3`` ...) in degrees per hour. Names as
    :func:`multical.kinematics.mdh.parameter_names`; errors name ``field_mm`` / ``field_deg``.
    """
    names = parameter_names(n_links)
    angle = is_angle(n_links)
    rate = np.zeros(5 * n_links)
    for fld, rates, want_angle in ((field_mm, mm_per_h, False), (field_deg, deg_per_h, True)):
        for name, value in rates.items():
            if name not in names:
                raise InputError(
                    fld, f"{name!r} is not an MDH parameter; use names such as theta2, a2, d4"
                )
            i = names.index(name)
            if bool(angle[i]) != want_angle:
                other = "--drift-deg-per-h" if angle[i] else "--drift-mm-per-h"
                raise InputError(
                    fld, f"{name} is {'an angle' if angle[i] else 'a length'}; give it in {other}"
                )
            if not np.isfinite(value):
                raise InputError(fld, f"{name}={value}: give a finite rate")
            rate[i] = np.deg2rad(value) if want_angle else value
    return (rate / SECONDS_PER_HOUR).reshape(n_links, 5)


@dataclass(frozen=True)
class Accuracy:
    """TCP position error of a model against the truth over the fixed workspace set (base
    frame, mm): ``rms_mm``, ``max_mm``, ``mean_mm`` over ``n`` configurations."""

    rms_mm: float
    max_mm: float
    mean_mm: float
    n: int


@dataclass(frozen=True)
class Measured:
    """One target as measured: joints_deg (N,) as reached; displacement_mm (3,) the three
    sensors along W, mm; open_loop_mm (3,) what they read at the commanded joints before any
    alignment; in_range : both within the sensors' half range; aligned, converged : whether
    the alignment loop ran and met its tolerance."""

    joints_deg: Array
    displacement_mm: Array
    open_loop_mm: Array
    in_range: bool
    aligned: bool
    converged: bool


class CellPhysics:
    """The truth of one cell.

    robot : nominal robot (flange model); rod : the measuring rod; errors : (N, 5) true TCP
    model errors (mm, rad), None for seeded :func:`random_errors`; T_base_W : (4, 4) the
    device's true pose; fixture_W_mm : (p, 3) datums of the mounting positions in W;
    drift_per_s : (N, 5) linear drift per simulated second; bump_at_s / bump_mm : the bump;
    sensor_sd_mm : reading noise; sensor_half_range_mm : the sensors' +-range; seed : for the
    errors (when drawn) and the noise.
    """

    def __init__(
        self,
        robot: Robot,
        rod: Rod,
        *,
        errors: ArrayLike | None,
        T_base_W: ArrayLike,
        fixture_W_mm: ArrayLike,
        drift_per_s: ArrayLike,
        bump_at_s: float | None,
        bump_mm: ArrayLike,
        sensor_sd_mm: float,
        sensor_half_range_mm: float,
        seed: int,
        alignment: Alignment | None = None,
    ) -> None:
        self.robot, self.rod = robot, rod
        self.nominal_tcp_mdh = rod.tcp_mdh(robot.mdh)
        self.errors = (
            random_errors(robot, rod, np.random.default_rng(seed))
            if errors is None
            else np.asarray(errors, dtype=float)
        )
        self.T_base_W = np.asarray(T_base_W, dtype=float)
        self.fixture_W_mm = np.asarray(fixture_W_mm, dtype=float)
        self.drift_per_s = np.asarray(drift_per_s, dtype=float)
        self.bump_at_s = bump_at_s
        self.bump_mm = np.asarray(bump_mm, dtype=float)
        self.sensor_sd_mm = float(sensor_sd_mm)
        self.sensor_half_range_mm = float(sensor_half_range_mm)
        self.alignment = alignment or Alignment()
        self.rng = np.random.default_rng([seed, 1])
        self._accuracy_q: Array | None = None

    # -- truth -----------------------------------------------------------------------------
    def truth_tcp_mdh(self, t_s: float) -> Array:
        """(N, 5) true TCP model at simulated time t_s (nominal + errors + drift), mm / rad."""
        return self.nominal_tcp_mdh + self.errors + self.drift_per_s * float(t_s)

    def truth_flange_mdh(self, t_s: float) -> Array:
        """(N, 5) true flange model at t_s (the shape of the service's parameter versions)."""
        return self.rod.flange_mdh(self.truth_tcp_mdh(t_s))

    def truth_rows(self, t_s: float) -> list[dict[str, float]]:
        """The true flange model as MDH rows in mm and degrees (design.md)."""
        return mdh_to_rows(self.truth_flange_mdh(t_s))

    def virtual_at(self, t_s: float) -> VirtualRobot:
        """The true (rigid) robot at t_s."""
        return VirtualRobot(self.robot, self.rod, self.truth_tcp_mdh(t_s) - self.nominal_tcp_mdh)

    def bumped(self, t_s: float) -> bool:
        return self.bump_at_s is not None and t_s >= self.bump_at_s

    def datum_W_mm(self, position: int, t_s: float) -> Array:
        """(3,) where the sensors of the device mounted at ``position`` (1-based) read zero,
        in the W frame of the unbumped device, mm."""
        P = self.fixture_W_mm[position - 1]
        return P - self.bump_mm if self.bumped(t_s) else P.copy()

    # -- measuring -------------------------------------------------------------------------
    def measure(self, joints_deg: ArrayLike, position: int, t_s: float, align: bool) -> Measured:
        """Command joints_deg (N,) to the true robot at t_s, align if asked, read the sensors."""
        if not 1 <= position <= len(self.fixture_W_mm):
            raise InputError(
                "position", f"is {position}; the fixture has {len(self.fixture_W_mm)} positions"
            )
        q = np.deg2rad(np.asarray(joints_deg, dtype=float))[None, :]
        vr = self.virtual_at(t_s)
        datum_W = self.datum_W_mm(position, t_s)
        ball_W = apply_T(inv_T(self.T_base_W), vr.ball_base_mm(q))[0]
        open_loop = ball_W - datum_W + self.rng.normal(0.0, self.sensor_sd_mm, 3)
        in_range = bool(np.all(np.abs(open_loop) <= self.sensor_half_range_mm))
        if not (align and in_range):
            return Measured(np.rad2deg(q[0]), open_loop, open_loop, in_range, False, False)
        res = align_to_datum(
            vr,
            q,
            apply_T(self.T_base_W, datum_W[None, :]),
            self.T_base_W[:3, :3],
            self.sensor_sd_mm,
            self.rng,
            self.alignment,
        )
        d = res.reading_W_mm[0]
        ok = bool(np.all(np.abs(d) <= self.sensor_half_range_mm))
        return Measured(np.rad2deg(res.q_rad[0]), d, open_loop, ok, True, bool(res.converged[0]))

    # -- accuracy --------------------------------------------------------------------------
    def accuracy_configurations_rad(self) -> Array:
        """(100, N) the fixed, seeded workspace configurations accuracy is scored on, rad."""
        if self._accuracy_q is None:
            self._accuracy_q = workspace_configurations(
                self.robot,
                ACCURACY_COUNT,
                np.random.default_rng(ACCURACY_SEED),
                self.nominal_tcp_mdh,
            )
        return self._accuracy_q

    def accuracy_mm(self, model: Any, t_s: float) -> Accuracy:
        """TCP position error of ``model`` against the truth at t_s (base frame, mm).

        model : the flange model as MDH rows ``[{theta_deg, d_mm, a_mm, alpha_deg, beta_deg}]``
        (the service's parameter versions, design.md), or an (N, 5) array in mm / rad. The rod
        is folded in as the service does; no registration (both live in the base frame).
        """
        flange = _flange_mdh(model, self.robot.n_joints)
        q = self.accuracy_configurations_rad()
        err = fk_tcp(self.rod.tcp_mdh(flange), q) - fk_tcp(self.truth_tcp_mdh(t_s), q)
        e = np.linalg.norm(err, axis=1)
        return Accuracy(float(np.sqrt(np.mean(e**2))), float(e.max()), float(e.mean()), len(e))


def _flange_mdh(model: Any, n_joints: int) -> Array:
    if isinstance(model, dict) and "mdh" in model:
        model = model["mdh"]  # a parameter version or result document
    if isinstance(model, list | tuple) and model and isinstance(model[0], dict):
        mdh = mdh_from_rows(list(model))
    else:
        mdh = np.asarray(model, dtype=float)
    if mdh.shape != (n_joints, 5):
        raise InputError(
            "model", f"has shape {mdh.shape}; expected {n_joints} MDH rows (flange model)"
        )
    return mdh
