"""DETMAX: rank-3 updates are exact, it beats the baselines, and finds a brute-force optimum."""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
import pytest

from multical.planning.collision import Cell
from multical.planning.design import design_rows, observability_of
from multical.planning.detmax import (
    _lemma,
    _woodbury,
    detmax,
    fedorov_polish,
    greedy,
    naive_exchange,
    pair_exchange_ratios,
    random_selection,
)
from multical.planning.pool import generate_pool
from multical.robots import Rod, staubli_tx90
from multical.simulate.session import PAPER_FIXTURE_W_MM, default_T_base_W


@cache
def _pool_rows() -> np.ndarray:
    robot, rod = staubli_tx90(), Rod(125, 500, 90)
    cell = Cell(default_T_base_W(), PAPER_FIXTURE_W_MM)
    pool = generate_pool(robot, rod, cell)
    return design_rows(rod.tcp_mdh(robot.mdh), pool.q_rad, cell.T_base_W)


def test_rank_three_updates_match_direct_determinants() -> None:
    G = _pool_rows()
    idx = np.random.default_rng(3).choice(len(G), 40, replace=False)  # every mounting
    M = np.einsum("kap,kaq->pq", G[idx], G[idx])
    Minv = np.linalg.inv(M)
    _, d_add = _lemma(G[:50], Minv, +1.0)
    _, d_rem = _lemma(G[idx], Minv, -1.0)
    ld = np.linalg.slogdet(M)[1]
    for j in range(50):
        direct = np.linalg.slogdet(M + G[j].T @ G[j])[1] - ld
        assert np.log(d_add[j]) == pytest.approx(direct, abs=1e-9)
    for k, i in enumerate(idx):
        direct = np.linalg.slogdet(M - G[i].T @ G[i])[1] - ld
        assert np.log(d_rem[k]) == pytest.approx(direct, abs=1e-8)
    up = _woodbury(Minv, G[7], +1.0)
    assert np.allclose(up, np.linalg.inv(M + G[7].T @ G[7]), rtol=1e-8, atol=1e-12)
    down = _woodbury(up, G[7], -1.0)
    assert np.allclose(down, Minv, rtol=1e-7, atol=1e-12)


def test_detmax_beats_greedy_and_random_selection() -> None:
    G = _pool_rows()
    rng = np.random.default_rng(5)
    best = detmax(G, 30, restarts=3, rng=rng)
    assert len(best.index) == 30 and len(set(best.index.tolist())) == 30
    o1 = best.observability.O1
    assert o1 == pytest.approx(observability_of(G[best.index]).O1)
    assert o1 >= greedy(G, 30).observability.O1
    rand = [random_selection(G, 30, np.random.default_rng(s)).observability.O1 for s in range(20)]
    assert o1 > 1.1 * np.median(rand)
    assert o1 > max(rand)


def test_lemma_exchange_makes_the_naive_exchanges_choices() -> None:
    G = _pool_rows()
    start = greedy(G, 30).index
    fast = detmax(G, 30, start=start, max_excursion=1)
    slow = naive_exchange(G, start)
    assert np.array_equal(fast.index, slow.index)
    assert fast.exchanges == slow.exchanges


def test_detmax_finds_the_brute_force_optimum_of_a_small_pool() -> None:
    G = _pool_rows()
    rng = np.random.default_rng(2)
    sub = G[rng.choice(len(G), 16, replace=False)]
    n = 12
    logdets = [
        np.linalg.slogdet(np.einsum("kap,kaq->pq", sub[list(c)], sub[list(c)]))[1]
        for c in itertools.combinations(range(16), n)
    ]
    best = max(logdets)
    sel = detmax(sub, n, restarts=4, rng=np.random.default_rng(0))
    got = np.linalg.slogdet(np.einsum("kap,kaq->pq", sub[sel.index], sub[sel.index]))[1]
    assert got == pytest.approx(best, abs=1e-9)


@pytest.mark.parametrize("criterion", ["O2", "O3", "O4", "O5"])
def test_other_indices_improve_on_their_start(criterion: str) -> None:
    G = _pool_rows()[::3]
    start = random_selection(G, 20, np.random.default_rng(1)).index
    before = getattr(observability_of(G[start]), criterion)
    after = detmax(G, 20, criterion=criterion, start=start)  # type: ignore[arg-type]
    assert getattr(after.observability, criterion) > before


def test_bad_sizes_name_the_argument() -> None:
    G = _pool_rows()
    with pytest.raises(ValueError, match="n = 5"):
        detmax(G, 5)
    with pytest.raises(ValueError, match="criterion"):
        detmax(G, 20, criterion="O9")  # type: ignore[arg-type]


def test_pair_exchange_ratios_match_direct_determinants() -> None:
    G = _pool_rows()[::4]
    members = np.random.default_rng(4).choice(len(G), 25, replace=False)
    M = np.einsum("kap,kaq->pq", G[members], G[members])
    d = pair_exchange_ratios(G, members, np.linalg.inv(M))
    outs = np.flatnonzero(~np.isin(np.arange(len(G)), members))
    ld = np.linalg.slogdet(M)[1]
    for o, i in [(0, 0), (5, 3), (len(outs) - 1, 24), (17, 11)]:
        j, k = outs[o], members[i]
        direct = np.linalg.slogdet(M - G[k].T @ G[k] + G[j].T @ G[j])[1] - ld
        assert np.log(d[o, i]) == pytest.approx(direct, abs=1e-8)


def test_fedorov_polish_never_lowers_o1_and_ends_at_a_pair_optimum() -> None:
    G = _pool_rows()[::2]
    sel = detmax(G, 25)
    idx, _ = fedorov_polish(G, sel.index)
    assert observability_of(G[idx]).O1 >= sel.observability.O1
    M = np.einsum("kap,kaq->pq", G[idx], G[idx])
    assert pair_exchange_ratios(G, idx, np.linalg.inv(M)).max() <= 1.0 + 1e-9


@pytest.mark.slow
def test_detmax_plans_identify_simulated_robots_better_than_random_plans() -> None:
    """Median over seeds of the calibrated model's error against the noise-free truth."""
    from multical.identify.calibrate import calibrate
    from multical.kinematics.mdh import fk_tcp
    from multical.simulate.session import (
        SimulationNoise,
        random_errors,
        simulate_session,
        simulate_validation,
    )
    from multical.validation import accuracy

    robot, rod = staubli_tx90(), Rod(125, 500, 90)
    cell = Cell(default_T_base_W(), PAPER_FIXTURE_W_MM)
    pool = generate_pool(robot, rod, cell)
    G = design_rows(rod.tcp_mdh(robot.mdh), pool.q_rad, cell.T_base_W)
    plan = detmax(G, 30, restarts=3, polish=True).index
    errs: dict[str, list[float]] = {"plan": [], "random": []}
    for s in range(16):
        e = random_errors(robot, rod, np.random.default_rng(500 + s))
        rand = random_selection(G, 30, np.random.default_rng(s)).index
        for name, idx in (("plan", plan), ("random", rand)):
            session, truth = simulate_session(
                robot,
                rod,
                errors=e,
                T_base_W=cell.T_base_W,
                configurations_rad=pool.q_rad[idx],
                position_index=pool.position_index[idx],
                noise=SimulationNoise.paper(),
                seed=700 + s,
            )
            q, p = simulate_validation(truth, robot, 100, noise_mm=0.0, seed=900 + s)
            errs[name].append(accuracy(fk_tcp(calibrate(session).tcp_mdh, q), p).mean_mm)
    plan_mm, rand_mm = np.array(errs["plan"]), np.array(errs["random"])
    assert np.median(plan_mm) < np.median(rand_mm)
    assert (plan_mm < rand_mm).sum() >= 10, (plan_mm, rand_mm)


@cache
def _pool_with_positions() -> tuple[np.ndarray, np.ndarray]:
    robot, rod = staubli_tx90(), Rod(125, 500, 90)
    cell = Cell(default_T_base_W(), PAPER_FIXTURE_W_MM)
    pool = generate_pool(robot, rod, cell)
    G = design_rows(rod.tcp_mdh(robot.mdh), pool.q_rad, cell.T_base_W)
    return G, pool.position_index


def test_cover_positions_gives_every_position_its_share_at_a_small_cost() -> None:
    from multical.measurement.errors import InputError
    from multical.planning.detmax import cover_positions

    G, pos = _pool_with_positions()
    sel = detmax(G, 30, rng=np.random.default_rng(1))
    before = np.bincount(pos[sel.index], minlength=5)
    covered = cover_positions(G, sel, pos, 5, 3)
    after = np.bincount(pos[covered.index], minlength=5)
    assert len(covered.index) == 30 and len(set(covered.index.tolist())) == 30
    assert after.min() >= 3, (before, after)
    # the exchange keeps what DETMAX chose where it can: the O1 given up is small
    o1 = observability_of(G[sel.index]).O1
    o1_cov = covered.observability.O1
    assert o1_cov > 0.95 * o1
    if before.min() >= 3:  # already covered: nothing changes
        assert np.array_equal(covered.index, sel.index)
    with pytest.raises(InputError, match="min_per_position"):
        cover_positions(G, sel, pos, 5, 7)
