"""Each comparison method on a noise-free robot recovers the truth, so a poor figure in the
study is the method's, not a bug; and each one's noise actually reaches its result."""

from __future__ import annotations

import numpy as np
import pytest

from multical.kinematics.mdh import fk_tcp, tcp_jacobian
from multical.robots import Rod, staubli_tx90
from multical.simulate import JointCompliance, VirtualRobot, random_errors
from multical.simulate.cpa import cpa_configurations, fit_circle, identify_cpa
from multical.simulate.methods import (
    ARTIFACT_TCP_MM,
    MethodNoise,
    attached_points,
    identify_1dm,
    identify_3dm,
    identify_6dm,
    pose_error_mask,
)
from multical.simulate.session import workspace_configurations
from multical.validation import registered_errors

ROBOT = staubli_tx90()
NOISE_FREE = MethodNoise(0.0, 0.0)
IDENTIFY = {
    "3dm": lambda v, rng, noise: identify_3dm(v, 30, noise, rng),
    "6dm": lambda v, rng, noise: identify_6dm(v, 30, noise, rng),
    "1dm": lambda v, rng, noise: identify_1dm(v, 90, noise, rng),
    "cpa": lambda v, rng, noise: identify_cpa(v, 5, noise, rng),
}


def _virtual(seed: int, rod: Rod = Rod(125.0, 500.0, 90.0)) -> VirtualRobot:  # noqa: B008
    return VirtualRobot(ROBOT, rod, random_errors(ROBOT, rod, np.random.default_rng(seed)))


def _validate(v: VirtualRobot, tcp_mdh: np.ndarray) -> np.ndarray:
    q = workspace_configurations(ROBOT, 100, np.random.default_rng(99), v.tcp_mdh)
    return registered_errors(fk_tcp(tcp_mdh, q), v.ball_base_mm(q))


@pytest.mark.parametrize("method", sorted(IDENTIFY))
@pytest.mark.parametrize("seed", [0, 1])
def test_noise_free_identification_recovers_the_truth(method, seed):
    v = _virtual(seed)
    res = IDENTIFY[method](v, np.random.default_rng(seed + 10), NOISE_FREE)
    assert res.success
    # The identified parameters are the true ones (the point set is unique for 3DM/1DM/CPA;
    # 6DM adds the tool orientation, which is zero in the truth here).
    np.testing.assert_allclose(res.tcp_mdh, v.tcp_mdh, atol=1e-8)
    assert _validate(v, res.tcp_mdh).max() < 1e-8
    assert _validate(v, v.nominal_tcp_mdh).mean() > 1.0  # there was something to find


def test_noise_free_recovery_holds_for_another_rod():
    v = _virtual(3, Rod(350.0, 450.0, 135.0))
    for method in IDENTIFY:
        res = IDENTIFY[method](v, np.random.default_rng(4), NOISE_FREE)
        np.testing.assert_allclose(res.tcp_mdh, v.tcp_mdh, atol=1e-8, err_msg=method)


@pytest.mark.parametrize("method", sorted(IDENTIFY))
def test_measurement_and_joint_noise_reach_the_result(method):
    v = _virtual(5)
    errs = {}
    for label, noise in {"s1": MethodNoise(0.02, 0.0), "s2": MethodNoise(0.0, 2e-5)}.items():
        res = IDENTIFY[method](v, np.random.default_rng(6), noise)
        errs[label] = _validate(v, res.tcp_mdh).mean()
    assert errs["s1"] > 1e-3 and errs["s2"] > 1e-3, errs
    assert max(errs.values()) < 1.0, errs  # and the identification still works


def test_unmodelled_compliance_limits_every_method_alike():
    rigid = _virtual(7)
    soft = VirtualRobot(ROBOT, rigid.rod, rigid.errors, compliance=JointCompliance())
    for method in ("3dm", "6dm"):
        res = IDENTIFY[method](soft, np.random.default_rng(8), NOISE_FREE)
        err = _validate(soft, res.tcp_mdh).mean()
        assert 0.01 < err < 0.5, (method, err)  # the rigid model cannot absorb gravity


def test_attached_point_jacobian_matches_finite_differences():
    v = _virtual(9)
    q = workspace_configurations(ROBOT, 4, np.random.default_rng(10))
    _, J = attached_points(v.tcp_mdh, q, ARTIFACT_TCP_MM)
    h = 1e-6
    for col in range(30):
        m = v.tcp_mdh.ravel().copy()
        m[col] += h
        p2, _ = attached_points(m.reshape(6, 5), q, ARTIFACT_TCP_MM)
        m[col] -= 2 * h
        p1, _ = attached_points(m.reshape(6, 5), q, ARTIFACT_TCP_MM)
        np.testing.assert_allclose(J[..., col], (p2 - p1) / (2 * h), atol=1e-5)
    # at the TCP itself it is the core's TCP Jacobian
    _, J0 = attached_points(v.tcp_mdh, q, np.zeros((1, 3)))
    np.testing.assert_allclose(J0[:, 0], tcp_jacobian(v.tcp_mdh, q)[1], atol=1e-12)


def test_pose_mask_adds_the_tool_orientation():
    mask = pose_error_mask(Rod(125, 500, 90).tcp_mdh(ROBOT.mdh))
    assert mask.sum() == 23 and mask[5, 3] and mask[5, 4]


def test_circle_fit_recovers_centre_normal_and_radius():
    rng = np.random.default_rng(11)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    u = np.cross(n, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    a = np.linspace(-0.6, 0.6, 7)
    pts = [100.0, -50.0, 20.0] + 300.0 * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * w)
    c, nn, r = fit_circle(pts)
    np.testing.assert_allclose(c, [100.0, -50.0, 20.0], atol=1e-9)
    np.testing.assert_allclose(nn, n, atol=1e-12)  # counter-clockwise order: +n
    assert r == pytest.approx(300.0)
    _, n_rev, _ = fit_circle(pts[::-1])
    np.testing.assert_allclose(n_rev, -n, atol=1e-12)


def test_cpa_sweeps_move_one_joint_at_a_time():
    q, which = cpa_configurations(5)
    home = q[which == -1][0]
    for i in range(6):
        moved = np.abs(q[which == i] - home) > 1e-12
        assert moved[:, i].sum() >= 4 and not np.delete(moved, i, axis=1).any()
