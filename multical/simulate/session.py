"""A small session simulator: a robot with known true errors measured by a MultiCal device.

It is the ground truth for tests and the demo. The planning issue replaces the random
configurations with observability-optimal ones; the simulation-study issue adds compliance,
rod sag and closed-loop alignment on top of this module rather than beside it.

Model of one reading at mounting position j (device frame W, true pose ``T_base_W``):
the controller, which knows only the nominal model, drives the ball to the datum
``T_base_W_guess P_j``; the real ball sits at ``f_true(q)``; the sensors read
``T_W_base f_true(q) - (P_j + datum error of this mounting)`` plus sensor noise; the joint
angles are recorded with encoder noise. Configurations come from random joint starts within
the limits, solved onto the datum by damped least squares (so their orientations are varied),
and are kept only above the fixture's table plane.

Realism, each source off by default (so existing sessions are unchanged): a
:class:`~multical.simulate.robot.VirtualRobot` adds joint compliance and rod sag to the true
ball; ``SimulationNoise.fixture_table_mm`` makes the true datums differ from the CMM table;
an :class:`~multical.simulate.alignment.Alignment` closes the loop on the sensor readings, so
the recorded configuration is where the real ball met the datum. ``SimulationNoise.paper()``
and :func:`paper_virtual_robot` are the paper's hardware.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from multical.identify.parameters import default_error_mask, is_angle
from multical.kinematics.mdh import THETA, chain, fk_tcp, jacobian_from_chain
from multical.kinematics.transforms import apply_T, from_rpy_rad, inv_T, make_T
from multical.measurement.session import Session
from multical.robots.model import Robot
from multical.robots.presets import staubli_tx90
from multical.robots.rod import Rod
from multical.simulate.alignment import Alignment, align_to_datum
from multical.simulate.robot import JointCompliance, RodSag, VirtualRobot

Array = NDArray[np.float64]

PAPER_FIXTURE_W_MM = np.array(
    [
        [0.0, 0.0, 0.0],
        [164.796, -1.234, -0.295],
        [83.911, 191.802, -0.584],
        [2.836, 384.875, -0.434],
        [167.969, 384.015, -1.195],
    ]
)
"""The paper's Table 1: datum of each mounting position in W, mm."""


def default_T_base_W() -> Array:
    """A placement inside the paper's recommended region: horizontal, 400-570 mm from axis 1,
    100 mm below the base frame, turned 2 deg about z (the true pose need not be known)."""
    return make_T(from_rpy_rad(np.deg2rad([0.05, -0.08, 2.0])), [400.0, -190.0, -100.0])


PAPER_MOUNTING_MEAN_MM = 0.0172
"""The paper's fast-lock repeatability: mean 3D mounting error 17.2 um (max 35 um)."""
PAPER_TABLE_RMS_MM = 0.020
"""Accuracy of the CMM arm that measured the fixture table (Table 1): 20 um, taken as 3D RMS."""
PAPER_ENCODER_SD_DEG = 0.0005
"""Joint noise giving ~0.01 mm at the TCP, within the TX90's 0.03 mm repeatability."""


def per_axis_sd_from_mean_3d(mean_mm: float) -> float:
    """Per-axis standard deviation of an isotropic 3D Gaussian with this mean length, mm."""
    return float(mean_mm / np.sqrt(8.0 / np.pi))


@dataclass(frozen=True)
class SimulationNoise:
    """Standard deviations of the simulated measurement, mm or rad (per axis).

    sensor_mm : each displacement reading; encoder_rad : each recorded joint angle;
    datum_mm : each mounting's datum (fast-lock repeatability; one draw per mounting);
    fixture_table_mm : the CMM table's error on positions 2..p (position 1 defines W), fixed
    for the fixture. Defaults: the sensor alone; :meth:`paper` is the paper's hardware.
    """

    sensor_mm: float = 0.003
    encoder_rad: float = 0.0
    datum_mm: float = 0.0
    fixture_table_mm: float = 0.0

    @classmethod
    def paper(cls) -> SimulationNoise:
        """3 um sensors, 17.2 um mean mounting error, 20 um table, 0.0005 deg encoders."""
        return cls(
            sensor_mm=0.003,
            encoder_rad=float(np.deg2rad(PAPER_ENCODER_SD_DEG)),
            datum_mm=per_axis_sd_from_mean_3d(PAPER_MOUNTING_MEAN_MM),
            fixture_table_mm=PAPER_TABLE_RMS_MM / np.sqrt(3.0),
        )


@dataclass(frozen=True)
class Truth:
    """What the simulator knows and the identification must find."""

    flange_mdh: Array  # (N, 5) true flange model
    tcp_mdh: Array  # (N, 5) true TCP model (rod folded in)
    T_base_W: Array  # (4, 4) true device pose
    errors: Array  # (N, 5) true errors of the TCP model against the nominal one
    virtual: VirtualRobot | None = None  # the true robot (compliance, sag); None: rigid
    datum_W_mm: Array | None = None  # (p, 3) actual datum of each mounting in W, mm

    def ball_base_mm(self, q_rad: Array) -> Array:
        """(n, 3) true ball centre (base frame, mm) for motor angles q_rad (n, N)."""
        if self.virtual is None:
            return fk_tcp(self.tcp_mdh, q_rad)
        return self.virtual.ball_base_mm(q_rad)


def paper_virtual_robot(
    rng: np.random.Generator,
    robot: Robot | None = None,
    rod: Rod | None = None,
    compliance: bool = True,
    rod_sag: bool = True,
) -> VirtualRobot:
    """A TX90-like true robot: :func:`random_errors` geometry, TX90-like joint compliance and
    an aluminium rod's sag (see :mod:`multical.simulate.robot`), each switchable."""
    robot = robot or staubli_tx90()
    rod = rod or Rod(125.0, 500.0, 90.0)
    return VirtualRobot(
        robot,
        rod,
        random_errors(robot, rod, rng),
        JointCompliance() if compliance else None,
        RodSag() if rod_sag else None,
    )


def random_errors(
    robot: Robot,
    rod: Rod,
    rng: np.random.Generator,
    length_sd_mm: float = 0.55,
    angle_sd_deg: float = 0.055,
    identifiable_only: bool = True,
) -> Array:
    """(N, 5) Gaussian MDH errors: lengths in mm, angles in rad.

    With ``identifiable_only`` the errors live on the default identifiable set, so a
    noise-free session determines them exactly (others would alias into those).
    The defaults give the TX90 the paper's uncalibrated 2.2 mm mean error over the workspace
    (measured: 2.23 mm over 40 draws x 100 configurations).
    """
    N = robot.n_joints
    ang = is_angle(N).reshape(N, 5)
    e = np.where(
        ang, rng.normal(0, np.deg2rad(angle_sd_deg), (N, 5)), rng.normal(0, length_sd_mm, (N, 5))
    )
    if identifiable_only:
        e = e * default_error_mask(rod.tcp_mdh(robot.mdh))
    return e


def solve_position_ik(
    mdh: Array,
    targets_base_mm: Array,
    q_start_rad: Array,
    iterations: int = 60,
    damping_mm: float = 1.0,
) -> tuple[Array, Array]:
    """Batched damped-least-squares IK of the TCP position, from given starts.

    mdh : (N, 5) TCP model; targets_base_mm : (n, 3); q_start_rad : (n, N).
    Returns joints (n, N) rad and the remaining position error (n,) mm. Redundant DOF stay
    near the start (minimum-norm steps), so varied starts give varied orientations.
    """
    q = np.array(q_start_rad, dtype=float, copy=True)
    lam2 = damping_mm**2
    for _ in range(iterations):
        ch = chain(mdh, q)
        err = targets_base_mm - ch.tcp_base
        Jq = np.transpose(jacobian_from_chain(ch)[THETA::5], (2, 1, 0))  # (n, 3, N)
        JJt = Jq @ np.swapaxes(Jq, 1, 2) + lam2 * np.eye(3)
        q += (np.swapaxes(Jq, 1, 2) @ np.linalg.solve(JJt, err[..., None]))[..., 0]
        if np.max(np.linalg.norm(err, axis=1)) < 1e-10:
            break
    return q, np.linalg.norm(targets_base_mm - fk_tcp(mdh, q), axis=1)


def _wrap(q: Array) -> Array:
    return (q + np.pi) % (2 * np.pi) - np.pi


def _above_table(mdh: Array, q: Array, table_z_mm: float, clearance_mm: float) -> NDArray[np.bool_]:
    z = chain(mdh, q).frames[2:-1, 2, :, 3]  # link origins 2..N-1 (the TCP sits on the device)
    return np.all(z > table_z_mm + clearance_mm, axis=0)


def reach_datum(
    robot: Robot,
    tcp_mdh: Array,
    target_base_mm: Array,
    count: int,
    rng: np.random.Generator,
    table_z_mm: float | None = None,
    clearance_mm: float = 80.0,
) -> Array:
    """``count`` joint configurations (count, N) putting the TCP on one point, within limits."""
    found: list[Array] = []
    lo, hi = robot.joint_limits_rad[:, 0], robot.joint_limits_rad[:, 1]
    span_lo, span_hi = np.maximum(lo, -np.pi), np.minimum(hi, np.pi)
    for _ in range(20):
        starts = rng.uniform(span_lo, span_hi, (max(4 * count, 32), robot.n_joints))
        q, err = solve_position_ik(
            tcp_mdh, np.broadcast_to(target_base_mm, (len(starts), 3)), starts
        )
        q = np.where((q < lo) | (q > hi), _wrap(q), q)
        ok = (err < 1e-6) & robot.within_limits(q)
        if table_z_mm is not None:
            ok &= _above_table(tcp_mdh, q, table_z_mm, clearance_mm)
        # Keep the wrist away from singularity (|sin q5| small) so every reading is informative.
        ok &= np.abs(np.sin(q[:, 4])) > 0.2 if robot.n_joints == 6 else ok
        found.extend(q[ok])
        if len(found) >= count:
            break
    if len(found) < count:
        raise RuntimeError(
            f"found only {len(found)} of {count} configurations reaching {target_base_mm}; "
            "move the fixture closer to the robot"
        )
    return np.array(found[:count])


def simulate_session(
    robot: Robot | None = None,
    rod: Rod | None = None,
    *,
    errors: Array | None = None,
    per_position: int = 8,
    fixture_W_mm: Array | None = None,
    T_base_W: Array | None = None,
    noise: SimulationNoise | None = None,
    seed: int | np.random.Generator = 0,
    configurations_rad: Array | None = None,
    position_index: NDArray[np.int64] | None = None,
    virtual: VirtualRobot | None = None,
    alignment: Alignment | None = None,
) -> tuple[Session, Truth]:
    """A simulated ``Session`` and its ``Truth``.

    errors : (N, 5) true TCP-model errors (default: :func:`random_errors`); per_position :
    readings per mounting; configurations_rad / position_index : use these joints instead of
    solving for new ones (reproduce a plan); virtual : the true robot (its robot, rod and
    errors replace those arguments; adds compliance and rod sag); alignment : align each
    reading in closed loop on the sensors (the configurations are then where the loop ends).
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    if virtual is not None:
        if errors is not None:
            raise ValueError("errors: give the true errors in virtual.errors, not both")
        robot, rod, errors = virtual.robot, virtual.rod, virtual.errors
    robot = robot or staubli_tx90()
    rod = rod or Rod(125.0, 500.0, 90.0)
    fixture = PAPER_FIXTURE_W_MM if fixture_W_mm is None else np.asarray(fixture_W_mm, float)
    T = default_T_base_W() if T_base_W is None else np.asarray(T_base_W, float)
    noise = noise or SimulationNoise()
    nominal = rod.tcp_mdh(robot.mdh)
    e = random_errors(robot, rod, rng) if errors is None else np.asarray(errors, float)
    true_tcp = nominal + e
    if configurations_rad is None:
        table_z = float(apply_T(T, fixture)[:, 2].min())
        qs, idx = [], []
        for j, P in enumerate(fixture):
            qs.append(reach_datum(robot, nominal, apply_T(T, P), per_position, rng, table_z))
            idx += [j] * per_position
        q_true = np.vstack(qs)
        pos = np.array(idx, dtype=np.int64)
    else:
        q_true = np.asarray(configurations_rad, float)
        pos = np.asarray(position_index, dtype=np.int64)
    datum_offset = rng.normal(0, noise.datum_mm, (len(fixture), 3))
    if noise.fixture_table_mm > 0:  # drawn only when on, so rigid sessions stay identical
        datum_offset[1:] += rng.normal(0, noise.fixture_table_mm, (len(fixture) - 1, 3))
    datum_W = fixture + datum_offset  # where the sensors read zero
    ball = fk_tcp(true_tcp, q_true) if virtual is None else virtual.ball_base_mm(q_true)
    if alignment is None:
        disp = apply_T(inv_T(T), ball) - datum_W[pos]
        disp = disp + rng.normal(0, noise.sensor_mm, disp.shape)
    else:
        vr = virtual or VirtualRobot(robot, rod, e)
        aligned = align_to_datum(
            vr, q_true, apply_T(T, datum_W[pos]), T[:3, :3], noise.sensor_mm, rng, alignment
        )
        q_true, disp = aligned.q_rad, aligned.reading_W_mm
    q_rec = q_true + rng.normal(0, noise.encoder_rad, q_true.shape)
    session = Session(robot, rod, fixture, pos, q_rec, disp)
    return session, Truth(rod.flange_mdh(true_tcp), true_tcp, T, e, virtual, datum_W)


def workspace_configurations(
    robot: Robot,
    count: int,
    rng: np.random.Generator,
    tcp_mdh: Array | None = None,
    floor_z_mm: float = -150.0,
) -> Array:
    """(count, N) random configurations over the joint ranges with the TCP above a floor."""
    mdh = robot.mdh if tcp_mdh is None else tcp_mdh
    lo, hi = robot.joint_limits_rad[:, 0], robot.joint_limits_rad[:, 1]
    out: list[Array] = []
    while len(out) < count:
        q = rng.uniform(np.maximum(lo, -np.pi), np.minimum(hi, np.pi), (2 * count, robot.n_joints))
        ok = fk_tcp(mdh, q)[:, 2] > floor_z_mm
        out.extend(q[ok])
    return np.array(out[:count])


def simulate_validation(
    truth: Truth, robot: Robot, count: int = 100, noise_mm: float = 0.043, seed: int = 1
) -> tuple[Array, Array]:
    """The paper's validation set: ``count`` whole-workspace joints (rad) and the TCP measured
    by a laser scanner (noise ``noise_mm``) in the base frame. Returns (joints (n, N), p (n, 3))."""
    rng = np.random.default_rng(seed)
    q = workspace_configurations(robot, count, rng, truth.tcp_mdh)
    p = truth.ball_base_mm(q) + rng.normal(0, noise_mm, (count, 3))
    return q, p
