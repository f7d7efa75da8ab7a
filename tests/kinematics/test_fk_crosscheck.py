"""Forward kinematics cross-checked against roboticstoolbox-python's ETS (independent code).

Hayati MDH link i: ``Rz(theta_i + q_i) Tz(d_i) Tx(a_i) Rx(alpha_i) Ry(beta_i)``, which is the
ETS ``Rz(theta) Rz(q) tz(d) tx(a) Rx(alpha) Ry(beta)``.

Note on the ETS: every joint is given an explicit ``jindex``. With roboticstoolbox 1.5 an
``ET.Rz()`` without one is auto-numbered 0 inside its own one-link ETS and keeps that index
when links are chained, so every joint of the chain would read ``q[0]``. The ETS is also
always evaluated with one spare (ignored) column of q: a single-joint ETS given an (n, 1)
trajectory returns one (4, 4) instead of (n, 4, 4), and a one-row q always comes back (4, 4).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pytest
from roboticstoolbox import ET

if TYPE_CHECKING:  # the class: mypy reads roboticstoolbox.ETS as the module of that name
    from roboticstoolbox.ets.ETS import ETS
else:  # roboticstoolbox 1.1 (the minimum) has no roboticstoolbox.ets
    from roboticstoolbox import ETS

from multical.kinematics.mdh import chain, fk_frames, fk_pose, fk_tcp
from multical.robots import Rod, staubli_tx90

TRANSLATION_TOL_MM = 1e-9
ROTATION_TOL = 1e-12
N_CONFIGS = 300


def link_ets(row: np.ndarray, jindex: int) -> ETS:
    theta, d, a, alpha, beta = (float(x) for x in row)
    return ET.Rz(theta) * ET.Rz(jindex=jindex) * ET.tz(d) * ET.tx(a) * ET.Rx(alpha) * ET.Ry(beta)


def prefix_ets(mdh: np.ndarray) -> list[ETS]:
    """ETS of the base -> frame i chain for i = 1..N."""
    out = []
    ets = ETS()
    for i, row in enumerate(mdh):
        ets = ets * link_ets(row, i)
        out.append(ets)
    return out


def ets_eval(ets: ETS, q: np.ndarray) -> np.ndarray:
    """(n, 4, 4) from q (n, N); joints are addressed by jindex, the spare column is ignored."""
    q_padded = np.hstack([q, np.zeros((q.shape[0], 1))])
    T = np.asarray(ets.eval(q_padded))
    if q.shape[0] == 1 and T.shape == (4, 4):  # a one-row trajectory comes back squeezed
        T = T[None]
    assert T.shape == (q.shape[0], 4, 4)
    return T


def random_table(rng: np.random.Generator, n_links: int) -> np.ndarray:
    """MDH table with every parameter nonzero, beta included (|beta| >= 0.1 rad)."""
    theta = rng.uniform(-np.pi, np.pi, n_links)
    d = rng.uniform(-600.0, 600.0, n_links)
    a = rng.uniform(-600.0, 600.0, n_links)
    alpha = rng.uniform(-np.pi, np.pi, n_links)
    beta = rng.choice([-1.0, 1.0], n_links) * rng.uniform(0.1, 1.5, n_links)
    mdh = np.column_stack([theta, d, a, alpha, beta])
    assert np.all(mdh[:, 4] != 0.0)
    return mdh


def random_q(rng: np.random.Generator, n_links: int, n: int = N_CONFIGS) -> np.ndarray:
    return rng.uniform(-2 * np.pi, 2 * np.pi, (n, n_links))


def tx90_tcp_table() -> np.ndarray:
    return Rod(125, 500, 90).tcp_mdh(staubli_tx90().mdh)


def rod_ets(rod: Rod) -> ETS:
    """The rod from its geometry: l1 along the flange z, then l2 at included angle gamma."""
    return ET.tz(rod.l1_mm) * ET.Ry(np.pi - np.deg2rad(rod.gamma_deg)) * ET.tz(rod.l2_mm)


def assert_frames_close(ours: np.ndarray, ref: np.ndarray) -> None:
    assert ours.shape == ref.shape
    assert np.max(np.abs(ours[..., :3, 3] - ref[..., :3, 3])) < TRANSLATION_TOL_MM
    assert np.max(np.abs(ours[..., :3, :3] - ref[..., :3, :3])) < ROTATION_TOL
    np.testing.assert_array_equal(
        ours[..., 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], ours[..., 3, :].shape)
    )


def check_all_frames(mdh: np.ndarray, q: np.ndarray) -> None:
    """Every frame of fk_frames, and fk_pose / fk_tcp, against the ETS prefixes."""
    n, N = q.shape
    ref = np.stack([ets_eval(e, q) for e in prefix_ets(mdh)], axis=1)  # (n, N, 4, 4)
    frames = fk_frames(mdh, q)
    assert frames.shape == (n, N, 4, 4)
    assert_frames_close(frames, ref)
    assert_frames_close(fk_pose(mdh, q), ref[:, -1])
    tcp = fk_tcp(mdh, q)
    assert tcp.shape == (n, 3)
    assert np.max(np.abs(tcp - ref[:, -1, :3, 3])) < TRANSLATION_TOL_MM


# --- The TX90 with the rod -----------------------------------------------------------------


def test_tx90_table_is_the_preset_with_rod_folded_in():
    # Guards the remaining tests against a preset that silently changed shape.
    mdh = tx90_tcp_table()
    assert mdh.shape == (6, 5)
    assert mdh[-1, 2] == pytest.approx(500.0)  # a6 = l2 sin(90 deg)
    assert mdh[-1, 1] == pytest.approx(100.0 + 125.0)  # d6 = flange d + l1 - l2 cos(90 deg)


def test_tx90_with_rod_all_frames_match_ets():
    rng = np.random.default_rng(90)
    mdh = tx90_tcp_table()
    check_all_frames(mdh, random_q(rng, 6))


def test_tx90_with_rod_within_joint_limits_matches_ets():
    rng = np.random.default_rng(91)
    robot = staubli_tx90()
    lo, hi = robot.joint_limits_rad.T
    q = rng.uniform(lo, hi, (N_CONFIGS, 6))
    check_all_frames(tx90_tcp_table(), q)


def test_tx90_tcp_matches_flange_ets_followed_by_rod_geometry():
    # Independent of Rod.tcp_mdh: the ball is the flange frame followed by the rod itself.
    rng = np.random.default_rng(92)
    robot = staubli_tx90()
    rod = Rod(125, 500, 90)
    q = random_q(rng, 6)
    ets = prefix_ets(robot.mdh)[-1] * rod_ets(rod)
    ref = ets_eval(ets, q)[:, :3, 3]
    ours = fk_tcp(rod.tcp_mdh(robot.mdh), q)
    assert np.max(np.abs(ours - ref)) < TRANSLATION_TOL_MM


@pytest.mark.parametrize("gamma_deg", [60.0, 90.0, 135.0])
def test_rod_fold_is_the_design_convention_for_tilted_last_link(gamma_deg):
    # design.md: the rod adds x_tool to the last a and z_tool to the last d. With a tilted
    # last link (alpha_N, beta_N != 0) that places the rod in the frame before Rx Ry, which is
    # where the ETS with alpha_N = beta_N = 0 puts it; alpha_N, beta_N never move the ball.
    rng = np.random.default_rng(93)
    rod = Rod(125, 500, gamma_deg)
    for n_links in (2, 6):
        flange = random_table(rng, n_links)
        untilted = flange.copy()
        untilted[-1, 3:] = 0.0
        q = random_q(rng, n_links, 50)
        ref = ets_eval(prefix_ets(untilted)[-1] * rod_ets(rod), q)[:, :3, 3]
        ours = fk_tcp(rod.tcp_mdh(flange), q)
        assert np.max(np.abs(ours - ref)) < TRANSLATION_TOL_MM
        tilted_ref = ets_eval(prefix_ets(flange)[-1] * rod_ets(rod), q)[:, :3, 3]
        assert np.max(np.abs(ours - tilted_ref)) > 1.0  # the convention differs from it


# --- Random tables, beta != 0 on every link ------------------------------------------------


@pytest.mark.parametrize("n_links", [1, 2, 3, 6, 7])
def test_random_tables_all_frames_match_ets(n_links):
    rng = np.random.default_rng(1000 + n_links)
    for _ in range(3):
        mdh = random_table(rng, n_links)
        check_all_frames(mdh, random_q(rng, n_links))


def test_random_table_large_joint_angles_match_ets():
    rng = np.random.default_rng(7)
    mdh = random_table(rng, 6)
    q = rng.uniform(-50.0, 50.0, (N_CONFIGS, 6))
    check_all_frames(mdh, q)


def test_beta_changes_fk_as_ets_does():
    # The beta column must actually enter: zeroing it moves the TCP, identically in both.
    rng = np.random.default_rng(8)
    mdh = random_table(rng, 4)
    q = random_q(rng, 4, 20)
    flat = mdh.copy()
    flat[:, 4] = 0.0
    moved = np.linalg.norm(fk_tcp(mdh, q) - fk_tcp(flat, q), axis=1)
    assert np.all(moved > 1.0)
    check_all_frames(flat, q)
    check_all_frames(mdh, q)


def test_chain_tcp_and_mid_axes_match_ets():
    # The raw frame layout of chain() is private (it changes with optimisation); its
    # documented views are tcp_base (n, 3) and x_mid (N, 3, n), the x axis after
    # Rz(theta_i + q_i) of link i, which the Jacobian uses as the a_i / alpha_i axis.
    rng = np.random.default_rng(9)
    N, n = 5, 100
    mdh = random_table(rng, N)
    q = random_q(rng, N, n)
    ch = chain(mdh, q)
    assert ch.x_mid.shape == (N, 3, n)
    prefixes = prefix_ets(mdh)
    for i in range(N):
        before = prefixes[i - 1] if i > 0 else ETS()
        mid = before * ET.Rz(float(mdh[i, 0])) * ET.Rz(jindex=i)
        x_ref = ets_eval(mid, q)[:, :3, 0]
        assert np.max(np.abs(ch.x_mid[i].T - x_ref)) < ROTATION_TOL
    tcp_ref = ets_eval(prefixes[-1], q)[:, :3, 3]
    assert ch.tcp_base.shape == (n, 3)
    assert np.max(np.abs(ch.tcp_base - tcp_ref)) < TRANSLATION_TOL_MM


# --- Input shapes ----------------------------------------------------------------------------


def test_one_dimensional_q_is_one_configuration():
    rng = np.random.default_rng(10)
    mdh = random_table(rng, 6)
    q = random_q(rng, 6, 1)[0]
    assert q.shape == (6,)
    ref = ets_eval(prefix_ets(mdh)[-1], q[None, :])
    tcp = fk_tcp(mdh, q)
    pose = fk_pose(mdh, q)
    frames = fk_frames(mdh, q)
    assert tcp.shape == (1, 3)
    assert pose.shape == (1, 4, 4)
    assert frames.shape == (1, 6, 4, 4)
    assert_frames_close(pose, ref)
    assert_frames_close(frames[:, -1], ref)
    assert np.max(np.abs(tcp - ref[:, :3, 3])) < TRANSLATION_TOL_MM


def test_list_inputs_are_accepted():
    mdh = tx90_tcp_table()
    q = [[0.1, -0.2, 0.3, 0.4, -0.5, 0.6]]
    np.testing.assert_allclose(fk_tcp(mdh.tolist(), q), fk_tcp(mdh, np.array(q)), rtol=0, atol=0)


@pytest.mark.parametrize("fk", [fk_tcp, fk_pose, fk_frames, chain])
@pytest.mark.parametrize("shape", [(4, 5), (4, 7), (5,), (7,), (2, 3, 6)])
def test_wrong_number_of_joints_raises_with_expected_shape(fk, shape):
    mdh = tx90_tcp_table()
    with pytest.raises(ValueError, match=r"expected \(n, 6\)"):
        fk(mdh, np.zeros(shape))


@pytest.mark.parametrize("n", [1, 255, 256, 257, 8192, 8193, 20_000])
def test_fk_tcp_matches_ets_across_batch_sizes(n):
    """Every batch size matches the ETS, with angles at and beyond +-pi and a nonzero beta."""
    rng = np.random.default_rng(n)
    mdh = Rod(125.0, 500.0, 90.0).tcp_mdh(staubli_tx90().mdh)
    mdh = mdh + rng.normal(0.0, 0.01, mdh.shape)
    q = rng.uniform(-3.0 * np.pi, 3.0 * np.pi, (n, 6))
    q[: n // 3, 0] = np.pi - mdh[0, 0]
    q[n // 3 : 2 * (n // 3), 3] = -np.pi - mdh[3, 0]
    ref = ets_eval(prefix_ets(mdh)[-1], q)[..., :3, 3].reshape(n, 3)
    assert np.max(np.abs(fk_tcp(mdh, q) - ref)) < TRANSLATION_TOL_MM
