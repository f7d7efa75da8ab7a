"""calibrate()'s parameter selection and the one SPD solve it shares with the solver."""

from __future__ import annotations

import numpy as np
import pytest

import multical
from multical.identify.parameters import default_error_mask, error_names
from multical.identify.solver import spd_solve
from multical.simulate import SimulationNoise, simulate_session


@pytest.fixture(scope="module")
def session() -> multical.Session:
    return simulate_session(per_position=8, seed=3, noise=SimulationNoise(sensor_mm=0.003))[0]


def test_a_boolean_mask_selects_what_the_names_select(session):
    """The three spellings of the default selection give the same answer; only the default
    one is recorded as "default" (a mask made calibrate() raise before the split)."""
    mask = default_error_mask(session.tcp_mdh).ravel()
    names = [n for n, m in zip(error_names(6), mask, strict=True) if m]
    by_default = multical.calibrate(session)
    by_mask = multical.calibrate(session, parameters=mask)
    by_names = multical.calibrate(session, parameters=names)
    for other in (by_mask, by_names):
        assert other.names == by_default.names
        np.testing.assert_array_equal(other.x, by_default.x)
        np.testing.assert_array_equal(other.T_base_W, by_default.T_base_W)
        assert other.options["parameters"] == "custom"
    assert by_default.options["parameters"] == "default"
    assert multical.calibrate(session, parameters="all").options["parameters"] == "all"


@pytest.mark.parametrize(
    ("parameters", "message"),
    [
        ("everything", r"parameters: is 'everything'; expected 'default', 'all'"),
        (["dtheta9"], r"parameters: unknown error 'dtheta9'"),
        (np.ones(7, dtype=bool), r"parameters: mask has 7 entries; expected 30"),
    ],
)
def test_a_bad_selection_names_the_argument(session, parameters, message):
    with pytest.raises(multical.InputError, match=message):
        multical.calibrate(session, parameters=parameters)


def test_spd_solve_solves_and_refuses_an_indefinite_matrix():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(6, 6))
    A = M @ M.T + 6 * np.eye(6)
    b = rng.normal(size=(6, 2))
    np.testing.assert_allclose(A @ spd_solve(A, b), b, atol=1e-12)
    with pytest.raises(np.linalg.LinAlgError, match="not positive definite"):
        spd_solve(-A, b)
