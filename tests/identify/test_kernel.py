"""The compiled identification kernel (``multical/_kernel.c``) against the numpy path.

``solve`` takes the kernel for the geometric, unweighted, full-rank identification where it
is built; ``use_kernel=False`` (and ``compiled.enabled(False)`` for ``calibrate``) is the
numpy path, the reference. Both must give the same answer to round-off (1e-9 mm is the
benchmark's contract; they agree to ~1e-12) and take the same iterations, on presets of
several geometries, from a perturbed start (more iterations, Jacobian refreshes), without
the linearised step, at the iteration limit; the kernel's FK and Jacobian equal the frame
walk's. Where the extension is not built these tests are skipped, and one checks that the
package then runs the numpy path (in a fresh interpreter that cannot import the kernel).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mdhtables import random_q, random_table

import multical
from multical.identify import compiled
from multical.identify.parameters import POSE_NAMES, default_error_mask, error_names
from multical.identify.solver import SolveOutput, SolverOptions, solve
from multical.kinematics.mdh import tcp_jacobian
from multical.kinematics.transforms import exp_so3, make_T
from multical.robots import preset
from multical.simulate import SimulationNoise, simulate_session

needs_kernel = pytest.mark.skipif(
    not compiled.built(), reason="multical._kernel is not built here (pip install -e .)"
)

TOL_MM = 1e-9


def solve_both(session, options=None):
    mask = default_error_mask(session.tcp_mdh).ravel()
    names = [n for n, m in zip(error_names(session.robot.n_joints), mask, strict=True) if m]
    args = (session.tcp_mdh, mask, session.joints_rad, session.p_W_mm, session.position_index)
    with compiled.enabled(True):
        fast = solve(*args, [*names, *POSE_NAMES], options)
    slow = solve(*args, [*names, *POSE_NAMES], options, use_kernel=False)
    return fast, slow


def assert_same(fast: SolveOutput, slow: SolveOutput) -> None:
    assert (fast.iterations, fast.n_fk, fast.n_jacobian) == (
        slow.iterations,
        slow.n_fk,
        slow.n_jacobian,
    )
    assert (fast.success, fast.message) == (slow.success, slow.message)
    np.testing.assert_allclose(fast.errors, slow.errors, rtol=0, atol=1e-11)
    np.testing.assert_allclose(fast.R_base_W, slow.R_base_W, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.t_base_W_mm, slow.t_base_W_mm, rtol=0, atol=TOL_MM)
    np.testing.assert_allclose(fast.residual_mm, slow.residual_mm, rtol=0, atol=TOL_MM)
    np.testing.assert_allclose(fast.r, slow.r, rtol=0, atol=TOL_MM)
    np.testing.assert_allclose(fast.J, slow.J, rtol=0, atol=TOL_MM)
    normal = slow.normal if slow.normal is not None else slow.J.T @ slow.J
    assert fast.normal is not None
    np.testing.assert_allclose(fast.normal, normal, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(fast.T_initial, slow.T_initial, rtol=0, atol=TOL_MM)
    assert fast.identifiability.rank == slow.identifiability.rank
    np.testing.assert_array_equal(fast.blind_axes_W, slow.blind_axes_W)


@needs_kernel
@pytest.mark.parametrize("model", ["staubli_tx90", "kr16", "ur5e", "irb2600"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kernel_solves_as_the_numpy_path(model, seed):
    try:
        robot = preset(model)
    except KeyError:
        pytest.skip(f"no preset {model}")
    session, _ = simulate_session(
        robot, per_position=8, seed=seed, noise=SimulationNoise(sensor_mm=0.003)
    )
    fast, slow = solve_both(session)
    assert fast.success
    assert_same(fast, slow)


@needs_kernel
@pytest.mark.parametrize(
    "options",
    [
        SolverOptions(linear_step=False),
        SolverOptions(max_iterations=1),
        SolverOptions(max_iterations=0),
        SolverOptions(linear_step=False, max_iterations=3),
        SolverOptions(initial_frame="eq4"),
    ],
    ids=["no-linear-step", "one-iteration", "no-iteration", "no-linear-step-3", "eq4"],
)
def test_kernel_follows_every_branch_of_the_loop(options):
    """From starts far from the solution the loop rejects steps, refreshes the Jacobian and
    runs out of iterations: the kernel must take the same branches."""
    session, _ = simulate_session(per_position=8, seed=3, noise=SimulationNoise(sensor_mm=0.003))
    fast, slow = solve_both(session, options)
    assert_same(fast, slow)


@needs_kernel
@pytest.mark.parametrize("turn_deg", [0.5, 5.0, 30.0])
def test_kernel_from_a_turned_start(turn_deg):
    session, _ = simulate_session(per_position=8, seed=4, noise=SimulationNoise(sensor_mm=0.01))
    from multical.kinematics.mdh import fk_tcp
    from multical.kinematics.transforms import kabsch

    T = kabsch(session.p_W_mm, fk_tcp(session.tcp_mdh, session.joints_rad))
    R = exp_so3(np.deg2rad(turn_deg) * np.array([0.3, -0.5, 0.8]) / np.sqrt(0.98)) @ T[:3, :3]
    start = make_T(R, T[:3, 3] + [3.0, -2.0, 1.0])
    fast, slow = solve_both(session, SolverOptions(initial_T_base_W=start))
    assert fast.n_jacobian >= 2
    assert_same(fast, slow)


@needs_kernel
def test_calibrate_with_the_kernel_gives_the_numpy_answer():
    for seed in range(5):
        session, _ = simulate_session(
            per_position=8, seed=seed, noise=SimulationNoise(sensor_mm=0.003)
        )
        with compiled.enabled(True):
            fast = multical.calibrate(session)
        with compiled.enabled(False):
            slow = multical.calibrate(session)
        np.testing.assert_allclose(fast.T_base_W, slow.T_base_W, rtol=0, atol=TOL_MM)
        np.testing.assert_allclose(fast.x, slow.x, rtol=0, atol=1e-11)
        q = session.joints_rad
        np.testing.assert_allclose(fast.model_tcp_mm(q), slow.model_tcp_mm(q), rtol=0, atol=TOL_MM)
        np.testing.assert_allclose(fast.std_errors, slow.std_errors, rtol=1e-8)
        np.testing.assert_allclose(fast.correlation, slow.correlation, rtol=0, atol=1e-8)
        assert fast.warnings == slow.warnings and fast.iterations == slow.iterations
        a, b = fast.observability.as_dict(), slow.observability.as_dict()
        assert a.keys() == b.keys()
        for key in a:
            assert a[key] == pytest.approx(b[key], rel=1e-10), key


@needs_kernel
def test_kernel_leaves_what_it_cannot_do_to_the_numpy_path():
    """All 5N errors (rank deficient: a reduced basis) and a weighted fit run the numpy path
    and give its answer exactly."""
    session, _ = simulate_session(per_position=8, seed=5, noise=SimulationNoise(sensor_mm=0.003))
    with compiled.enabled(True):
        fast = multical.calibrate(session, parameters="all")
    with compiled.enabled(False):
        slow = multical.calibrate(session, parameters="all")
    assert fast.rank < len(fast.names)
    np.testing.assert_array_equal(fast.T_base_W, slow.T_base_W)
    np.testing.assert_array_equal(fast.x, slow.x)


@needs_kernel
@pytest.mark.parametrize("n_links", [1, 2, 6, 7])
@pytest.mark.parametrize("n", [1, 40])
def test_kernel_fk_and_jacobian_equal_the_frame_walk(n_links, n):
    rng = np.random.default_rng(10 * n_links + n)
    for _ in range(4):
        mdh = random_table(rng, n_links)
        q = random_q(rng, n_links, n)
        sel = np.flatnonzero(rng.random(5 * n_links) < 0.6)
        p_walk, J_walk = tcp_jacobian(mdh, q)
        tcp = np.empty((n, 3))
        J = np.full((3 * n, len(sel) + 6), np.nan)
        compiled.tcp_jacobian(mdh, np.cos(q), np.sin(q), sel, tcp, J)
        reach_m = max(float(np.abs(mdh[:, 1:3]).sum()) / 1000.0, 1.0)
        np.testing.assert_allclose(tcp, p_walk, rtol=0, atol=1e-12 * reach_m)
        expected = J_walk[:, :, sel].reshape(3 * n, len(sel))
        np.testing.assert_allclose(J[:, : len(sel)], expected, rtol=0, atol=1e-12 * reach_m)
        assert np.isnan(J[:, len(sel) :]).all()  # the pose columns are left alone


@needs_kernel
def test_kernel_checks_its_buffers():
    mdh = random_table(np.random.default_rng(0), 6)
    q = np.zeros((4, 6))
    with pytest.raises(ValueError, match="tcp"):
        compiled.tcp_jacobian(mdh, np.cos(q), np.sin(q), np.arange(3), np.empty((3, 3)), None)
    with pytest.raises(ValueError, match="sel"):
        compiled.tcp_jacobian(mdh, np.cos(q), np.sin(q), np.array([30]), np.empty((4, 3)), None)


def test_without_the_kernel_the_package_runs_the_numpy_path(tmp_path: Path):
    """In a fresh interpreter where ``multical._kernel`` cannot be imported (as where no
    compiler was found at install), calibrate runs the numpy path and gives its answer."""
    code = (
        "import sys; sys.modules['multical._kernel'] = None\n"
        "import numpy as np, multical\n"
        "from multical.identify import compiled\n"
        "from multical.simulate import SimulationNoise, simulate_session\n"
        "assert not compiled.built() and not compiled.available()\n"
        "s, _ = simulate_session(per_position=8, seed=0, noise=SimulationNoise(sensor_mm=0.003))\n"
        "r = multical.calibrate(s)\n"
        f"np.save({str(tmp_path / 'T.npy')!r}, r.T_base_W)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(multical.__file__).parent.parent)}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=120)
    session, _ = simulate_session(per_position=8, seed=0, noise=SimulationNoise(sensor_mm=0.003))
    with compiled.enabled(False):
        expected = multical.calibrate(session).T_base_W
    np.testing.assert_array_equal(np.load(tmp_path / "T.npy"), expected)


def test_multical_kernel_0_selects_the_numpy_path():
    code = "from multical.identify import compiled\nprint(compiled.available())\n"
    env = {
        **os.environ,
        "PYTHONPATH": str(Path(multical.__file__).parent.parent),
        "MULTICAL_KERNEL": "0",
    }
    out = subprocess.run(
        [sys.executable, "-c", code], check=True, env=env, timeout=60, capture_output=True
    )
    assert out.stdout.decode().strip() == "False"


def test_the_kernel_is_built_where_the_run_requires_it() -> None:
    """CI (``.ci/run`` sets ``MULTICAL_REQUIRE_KERNEL=1``) builds the kernel with the package:
    there its tests must run, not skip because the build was quietly left out (setup.py's
    extension is optional, so a failed compile would otherwise go unnoticed)."""
    if os.environ.get("MULTICAL_REQUIRE_KERNEL", "0") != "1":
        pytest.skip("MULTICAL_REQUIRE_KERNEL is not 1: the numpy path is allowed here")
    assert compiled.built(), "multical._kernel did not build: see `pip install -e .`'s output"
