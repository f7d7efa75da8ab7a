"""The virtual robot and device: every realism source on/off, sized, and physically right."""

from __future__ import annotations

import numpy as np
import pytest

from multical.kinematics.mdh import fk_pose, fk_tcp
from multical.kinematics.transforms import apply_T, inv_T
from multical.robots import Rod, staubli_tx90
from multical.simulate import (
    Alignment,
    JointCompliance,
    RodSag,
    SimulationNoise,
    VirtualRobot,
    paper_virtual_robot,
    per_axis_sd_from_mean_3d,
    random_errors,
    simulate_session,
    workspace_configurations,
)
from multical.simulate.robot import GRAVITY_M_S2
from multical.validation import registered_errors

ROBOT = staubli_tx90()
ROD = Rod(125.0, 500.0, 90.0)


def _rigid(seed: int = 0) -> VirtualRobot:
    return VirtualRobot(ROBOT, ROD, random_errors(ROBOT, ROD, np.random.default_rng(seed)))


def test_all_sources_off_is_the_rigid_mdh_model():
    v = _rigid()
    q = workspace_configurations(ROBOT, 50, np.random.default_rng(1))
    np.testing.assert_allclose(v.ball_base_mm(q), fk_tcp(v.tcp_mdh, q), atol=1e-12)


def test_virtual_robot_without_extras_reproduces_the_legacy_session_exactly():
    v = _rigid(4)
    s_old, _ = simulate_session(errors=v.errors, seed=7, per_position=4)
    s_new, truth = simulate_session(virtual=v, seed=7, per_position=4)
    np.testing.assert_array_equal(s_old.joints_rad, s_new.joints_rad)
    np.testing.assert_array_equal(s_old.displacement_mm, s_new.displacement_mm)
    assert truth.virtual is v


def test_gravity_torque_is_minus_the_gradient_of_potential_energy():
    comp = JointCompliance()
    v = VirtualRobot(ROBOT, ROD, np.zeros((6, 5)))
    q = workspace_configurations(ROBOT, 5, np.random.default_rng(2))

    def potential_J(qq: np.ndarray) -> np.ndarray:
        from multical.kinematics.mdh import chain

        o = np.transpose(chain(v.tcp_mdh, qq).frames[..., 3], (0, 2, 1))
        z = sum(m.mass_kg * 0.5 * (o[m.frame_a, :, 2] + o[m.frame_b, :, 2]) for m in comp.masses)
        return np.asarray(GRAVITY_M_S2 * z / 1000.0)  # N m

    tau = comp.torques_Nm(v.tcp_mdh, q)
    h = 1e-6
    for c, j in enumerate(comp.joints):
        dq = np.zeros(6)
        dq[j - 1] = h
        grad = (potential_J(q + dq) - potential_J(q - dq)) / (2 * h)
        np.testing.assert_allclose(tau[:, c], -grad, rtol=1e-6, atol=1e-6)


def test_compliance_is_sized_and_switchable():
    q = workspace_configurations(ROBOT, 400, np.random.default_rng(3))
    rigid = _rigid()
    soft = VirtualRobot(ROBOT, ROD, rigid.errors, compliance=JointCompliance())
    d = np.linalg.norm(soft.ball_base_mm(q) - rigid.ball_base_mm(q), axis=1)
    assert 0.03 < d.mean() < 0.3  # tenths of a mm, as on a real 6-axis arm
    stiffer = JointCompliance(stiffness_Nm_per_rad=(1.2e6, 6.0e5))
    d2 = np.linalg.norm(
        VirtualRobot(ROBOT, ROD, rigid.errors, compliance=stiffer).ball_base_mm(q)
        - rigid.ball_base_mm(q),
        axis=1,
    )
    np.testing.assert_allclose(d2, d / 2, rtol=0.01)  # linear in 1/k
    dq = soft.link_angles_rad(q) - q
    assert np.all(dq[:, [0, 3, 4, 5]] == 0) and np.all(np.abs(dq[:, 1]) > 0)


def test_rod_sag_is_a_cantilever_growing_with_length_cubed_along_gravity():
    sag = RodSag(tip_sag_mm_at_1m=1.0)
    # TCP frame with flange z pointing down: segment 2 (gamma 90) lies along x, horizontal.
    R = np.diag([1.0, -1.0, -1.0])[None]
    for l2 in (250.0, 500.0):
        off = sag.offset_base_mm(Rod(1e-9, l2, 90.0), R)[0]
        np.testing.assert_allclose(off, [0, 0, -((l2 / 1000) ** 3)], atol=1e-9)
    # A vertical segment does not sag; turning the rod turns the sag with it.
    assert np.allclose(sag.offset_base_mm(Rod(1e-9, 500.0, 180.0), R), 0.0, atol=1e-12)
    tilted = sag.offset_base_mm(Rod(1e-9, 500.0, 135.0), R)[0]
    np.testing.assert_allclose(tilted[2], -0.125 * 0.5, rtol=1e-9)  # |g_perp| = sin^2 45


def test_rod_sag_switches_on_and_off_in_the_virtual_robot():
    q = workspace_configurations(ROBOT, 100, np.random.default_rng(4))
    rigid = _rigid()
    sag = VirtualRobot(ROBOT, ROD, rigid.errors, rod_sag=RodSag())
    d = sag.ball_base_mm(q) - rigid.ball_base_mm(q)
    T = fk_pose(rigid.tcp_mdh, q)
    np.testing.assert_allclose(d, RodSag().offset_base_mm(ROD, T[:, :3, :3]), atol=1e-12)
    assert np.all(d[:, 2] <= 1e-12)  # always downward


def test_uncalibrated_errors_match_the_papers_robot():
    rng = np.random.default_rng(5)
    means, maxs = [], []
    for _ in range(10):
        v = paper_virtual_robot(rng, compliance=False, rod_sag=False)
        q = workspace_configurations(ROBOT, 100, rng, v.tcp_mdh)
        d = registered_errors(fk_tcp(v.nominal_tcp_mdh, q), v.ball_base_mm(q))
        means.append(d.mean())
        maxs.append(d.max())
    assert 1.7 < np.mean(means) < 2.8  # paper: 2.211 mm mean
    assert 3.5 < np.mean(maxs) < 7.0  # paper: 6.245 mm max


def test_mounting_and_table_errors_are_sized_as_in_the_paper():
    noise = SimulationNoise.paper()
    assert per_axis_sd_from_mean_3d(0.0172) == pytest.approx(0.01078, abs=1e-5)
    rng = np.random.default_rng(6)
    e = rng.normal(0, noise.datum_mm, (20000, 3))
    assert np.linalg.norm(e, axis=1).mean() == pytest.approx(0.0172, rel=0.02)
    offs = []
    for seed in range(30):
        _, truth = simulate_session(noise=noise, seed=seed, per_position=2)
        offs.append(truth.datum_W_mm - np.asarray(_PAPER))
    o = np.array(offs)
    # position 1 has only the mounting error; the others add the 20 um table error
    rms1 = np.sqrt(np.mean(np.sum(o[:, 0] ** 2, axis=1)))
    rms_rest = np.sqrt(np.mean(np.sum(o[:, 1:] ** 2, axis=2)))
    assert rms1 == pytest.approx(noise.datum_mm * np.sqrt(3), rel=0.3)
    assert rms_rest == pytest.approx(np.sqrt(rms1**2 + 0.020**2), rel=0.3)


_PAPER = [
    [0.0, 0.0, 0.0],
    [164.796, -1.234, -0.295],
    [83.911, 191.802, -0.584],
    [2.836, 384.875, -0.434],
    [167.969, 384.015, -1.195],
]


def test_closed_loop_alignment_puts_the_real_ball_on_the_actual_datum():
    v = paper_virtual_robot(np.random.default_rng(7))
    noise = SimulationNoise.paper()
    open_loop, _ = simulate_session(virtual=v, noise=noise, seed=8, per_position=4)
    session, truth = simulate_session(
        virtual=v, noise=noise, seed=8, per_position=4, alignment=Alignment()
    )
    assert np.abs(open_loop.displacement_mm).max() > 0.5  # nominal model alone: mm off
    assert np.abs(session.displacement_mm).max() <= Alignment().tolerance_mm  # small readings
    # Where the loop stopped, the true ball sits on the actual datum up to the reading.
    ball_W = apply_T(inv_T(truth.T_base_W), v.ball_base_mm(session.joints_rad))
    assert truth.datum_W_mm is not None  # the virtual robot's actual datums are recorded
    gap = ball_W - truth.datum_W_mm[session.position_index]
    # joints are recorded with encoder noise, so allow its TCP effect (~0.01 mm) on top
    assert np.abs(gap - session.displacement_mm).max() < 0.05
