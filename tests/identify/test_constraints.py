"""Point constraints over several placements: known-truth recovery, the Jacobian, validation,
the choice of a setting by cross-validation."""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from multical.identify import constraints as C
from multical.identify.constraint_selection import joint_space_folds, select_setting
from multical.identify.constraints import ball_in_base_mm, calibrate_constraints, mukca_spread_mm
from multical.identify.parameters import error_names
from multical.measurement.constraints import ConstraintSession, load_constraints
from multical.measurement.errors import InputError
from multical.robots.presets import preset
from tests.support.constraints import CENTRES_RAD, SOCKETS_X_MM, TOOL_START_MM, TOOL_TRUE_MM
from tests.support.constraints import ik_to_ball as _ik


def simulate(errors: dict[str, float], n_per_socket: int = 12, seed: int = 1) -> ConstraintSession:
    """Three placements of a two-socket fixture, the TX90 with ``errors`` and TOOL_TRUE_MM."""
    robot = preset("staubli_tx90")
    names = error_names(robot.n_joints)
    flat = robot.mdh.ravel().copy()
    for name, v in errors.items():
        flat[names.index(name)] += v
    truth = flat.reshape(robot.mdh.shape)
    rng = np.random.default_rng(seed)
    q_all, place, socket = [], [], []
    centres = CENTRES_RAD
    for j, qc in enumerate(centres):
        c = ball_in_base_mm(truth, TOOL_TRUE_MM, qc[None])[0]
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        for k, x in enumerate(SOCKETS_X_MM):
            for _ in range(n_per_socket):
                q0 = qc + rng.uniform(-0.5, 0.5, 6)
                q_all.append(_ik(truth, TOOL_TRUE_MM, q0, c + x * u))
                place.append(j)
                socket.append(k)
    return ConstraintSession(
        robot,
        np.array(q_all),
        np.array(place, dtype=np.int64),
        np.array(socket, dtype=np.int64),
        ("a", "b", "c"),
        SOCKETS_X_MM,
        TOOL_START_MM,
    )


@pytest.fixture(scope="module")
def identified() -> list[str]:
    return list(calibrate_constraints(simulate({})).errors)


def test_recovers_a_simulated_truth_noise_free(identified: list[str]) -> None:
    rng = np.random.default_rng(7)
    truth = {
        n: float(rng.normal(scale=1e-3 if n.startswith(("dtheta", "dalpha", "dbeta")) else 0.5))
        for n in identified
    }
    session = simulate(truth)
    res = calibrate_constraints(session)
    assert res.success, res.message
    assert list(res.errors) == identified
    for n, v in truth.items():
        assert res.errors[n] == pytest.approx(v, abs=1e-6), n
    np.testing.assert_allclose(res.tool_frameN_mm, TOOL_TRUE_MM, atol=1e-6)
    assert np.abs(res.residual_base_mm).max() < 1e-6
    # a rigid base motion is not identifiable from free placements
    assert {"dtheta1", "dd1"} <= set(res.left_out)
    for j in range(3):
        s = session.only([session.placements[j]])
        assert mukca_spread_mm(res.predict_base_mm(s.joints_rad), s.socket_index) < 1e-6


def test_jacobian_matches_finite_differences() -> None:
    session = simulate({"da2": 0.3}, n_per_socket=3)
    sel = np.arange(30)
    model = C._Model(session, sel)
    s = C._initial_state(model, session, TOOL_START_MM)
    _, J = model.evaluate(s)
    h = 1e-6
    for i in range(model.n_x):
        dx = np.zeros(model.n_x)
        dx[i] = h
        rp, _ = model.evaluate(C._retract(s, dx, 30))
        rm, _ = model.evaluate(C._retract(s, -dx, 30))
        np.testing.assert_allclose((rp - rm) / (2 * h), J[:, :, i], atol=1e-5)


def test_huber_and_ridge_run_and_report() -> None:
    session = simulate({"da2": 0.3}, n_per_socket=4)
    res = calibrate_constraints(session, robust="huber", ridge_mm=10.0)
    assert res.robust is not None and res.to_dict()["robust"]["loss"] == "huber"
    assert res.to_dict()["ridge_mm"] == 10.0


def test_metric_is_the_mean_distance_from_each_sockets_centroid() -> None:
    p = np.array([[1.0, 0, 0], [-1.0, 0, 0], [10.0, 3, 0], [10.0, -3, 0], [10.0, 0, 0]])
    s = np.array([0, 0, 1, 1, 1])
    # socket 0: 1, 1; socket 1 centroid (10, 0): 3, 3, 0 -> (1 + 1 + 3 + 3 + 0) / 5
    assert mukca_spread_mm(p, s) == pytest.approx(8 / 5)


def _doc() -> dict[str, Any]:
    return copy.deepcopy(simulate({}, n_per_socket=2).to_dict())


def test_round_trip_through_the_session_document() -> None:
    session = simulate({}, n_per_socket=2)
    back = load_constraints(session.to_dict())
    np.testing.assert_allclose(back.joints_rad, session.joints_rad, atol=1e-12)
    assert back.placements == session.placements
    np.testing.assert_array_equal(back.socket_index, session.socket_index)


@pytest.mark.parametrize(
    ("edit", "field", "fix"),
    [
        (
            lambda d: d["constraints"].update(kind="tracker"),
            "constraints.kind",
            "point-constraints",
        ),
        (
            lambda d: d["constraints"].update(sockets_x_mm=[0]),
            "constraints.sockets_x_mm",
            "at least 2",
        ),
        (
            lambda d: d["constraints"].update(sockets_x_mm=[0, 0]),
            "constraints.sockets_x_mm",
            "repeats",
        ),
        (
            lambda d: d["constraints"]["placements"][1]["readings"][0].update(socket=2),
            "constraints.placements[1].readings[0].socket",
            "0..1",
        ),
        (
            lambda d: d["constraints"]["placements"][0]["readings"][1]["joints_deg"].pop(),
            "constraints.placements[0].readings[1].joints_deg",
            "6 joints",
        ),
        (
            lambda d: d["constraints"]["placements"][2].update(name="a"),
            "constraints.placements[2].name",
            "twice",
        ),
        (
            lambda d: [r.update(socket=0) for r in d["constraints"]["placements"][0]["readings"]],
            "constraints.placements[0].readings",
            "at least 2 sockets",
        ),
        (
            lambda d: d["constraints"]["placements"][0]["readings"].pop(),
            "constraints.placements[0].readings",
            "socket 1 has one reading",
        ),
        (
            lambda d: d["constraints"].update(tool_frameN_mm=[0, 0, 2e5]),
            "constraints.tool_frameN_mm[2]",
            "mm",
        ),
    ],
)
def test_validation_names_the_field_and_the_fix(
    edit: Callable[[dict[str, Any]], object], field: str, fix: str
) -> None:
    doc = _doc()
    edit(doc)
    with pytest.raises(InputError) as err:
        load_constraints(doc)
    assert err.value.field == field
    assert fix in err.value.reason


def test_bad_options_are_refused() -> None:
    session = simulate({}, n_per_socket=2)
    with pytest.raises(InputError, match="robust"):
        calibrate_constraints(session, robust="cauchy")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="ridge_mm"):
        calibrate_constraints(session, ridge_mm=-1.0)
    with pytest.raises(InputError, match="dtheta2"):
        calibrate_constraints(session, parameters=["dfoo"])


def test_standard_errors_are_the_covariance_of_the_unscaled_unknowns() -> None:
    clean = simulate({"da2": 0.3}, n_per_socket=6)
    noisy = ConstraintSession(
        clean.robot,
        clean.joints_rad + np.random.default_rng(3).normal(scale=2e-4, size=clean.joints_rad.shape),
        clean.placement_index,
        clean.socket_index,
        clean.placements,
        clean.sockets_x_mm,
        clean.tool_frameN_mm,
    )
    res = calibrate_constraints(noisy)
    names = error_names(6)
    sel = np.array([names.index(n) for n in res.errors], dtype=np.int64)
    model = C._Model(noisy, sel)
    state = C._State(
        np.array(list(res.errors.values())),
        res.tool_frameN_mm,
        res.line_origin_base_mm,
        res.line_direction_base,
    )
    r, J = model.evaluate(state)
    J2 = J.reshape(-1, model.n_x)
    factor = float(np.sum(r**2)) / (J2.shape[0] - J2.shape[1])
    expected = np.sqrt(np.diag(np.linalg.inv(J2.T @ J2)) * factor)
    np.testing.assert_allclose(res.std_errors, expected, rtol=1e-4)


def test_a_device_reading_loader_names_the_constraint_loader() -> None:
    from multical.measurement.session import load_measurements

    with pytest.raises(InputError, match="load_constraints"):
        load_measurements(simulate({}, n_per_socket=2).to_dict())


def _one_placement(
    errors: dict[str, float], qc: list[float], n_per_socket: int, noise_rad: float, seed: int
) -> ConstraintSession:
    """One placement of the fixture reached around ``qc`` by the TX90 with ``errors``, the
    recorded joints with Gaussian noise of ``noise_rad`` (an encoder's or backlash's)."""
    robot = preset("staubli_tx90")
    names = error_names(robot.n_joints)
    flat = robot.mdh.ravel().copy()
    for name, v in errors.items():
        flat[names.index(name)] += v
    truth = flat.reshape(robot.mdh.shape)
    rng = np.random.default_rng(seed)
    c = ball_in_base_mm(truth, TOOL_TRUE_MM, np.array(qc)[None])[0]
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    q_all, socket = [], []
    for k, x in enumerate(SOCKETS_X_MM):
        for _ in range(n_per_socket):
            q = _ik(truth, TOOL_TRUE_MM, np.array(qc) + rng.uniform(-0.5, 0.5, 6), c + x * u)
            q_all.append(q + rng.normal(scale=noise_rad, size=6))
            socket.append(k)
    n = len(q_all)
    return ConstraintSession(
        robot,
        np.array(q_all),
        np.zeros(n, dtype=np.int64),
        np.array(socket, dtype=np.int64),
        ("a",),
        SOCKETS_X_MM,
        TOOL_START_MM,
    )


SETTINGS: dict[str, dict[str, Any]] = {"plain": {}, "ridge 3 mm": {"ridge_mm": 3.0}}


def test_joint_space_folds_hold_out_a_region_of_every_socket() -> None:
    session = simulate({}, n_per_socket=6)
    folds = joint_space_folds(session, 3, seed=0)
    every = np.sort(np.concatenate(folds))
    np.testing.assert_array_equal(every, np.arange(session.n_readings))  # a partition
    for test in folds:
        train = np.setdiff1d(np.arange(session.n_readings), test)
        for j in range(3):
            for k in (0, 1):
                group = (session.placement_index == j) & (session.socket_index == k)
                assert 0 < np.count_nonzero(group[test]) < 6
                assert np.count_nonzero(group[train]) > 0
    # the held-out readings of a group are nearer each other in joint space than random ones
    rows = np.flatnonzero((session.placement_index == 0) & (session.socket_index == 0))
    q = session.joints_rad[rows]
    labels = np.array([next(f for f, t in enumerate(folds) if i in t) for i in rows])
    within = np.mean([np.linalg.norm(q[a] - q[b]) for a in range(6) for b in range(6)
                      if a != b and labels[a] == labels[b]])  # fmt: skip
    between = np.mean([np.linalg.norm(q[a] - q[b]) for a in range(6) for b in range(6)
                       if labels[a] != labels[b]])  # fmt: skip
    assert within < between


def test_selection_keeps_the_free_fit_noise_free_and_it_recovers_the_truth(
    identified: list[str],
) -> None:
    rng = np.random.default_rng(7)
    truth = {
        n: float(rng.normal(scale=1e-3 if n.startswith(("dtheta", "dalpha", "dbeta")) else 0.5))
        for n in identified
    }
    session = simulate(truth, n_per_socket=6)
    sel = select_setting(session, SETTINGS, n_folds=3, seeds=(0,))
    assert sel.chosen == "plain"
    assert sel.scores_mm["plain"] < 1e-6 < sel.scores_mm["ridge 3 mm"]
    res = calibrate_constraints(session, **SETTINGS[sel.chosen])
    for n, v in truth.items():
        assert res.errors[n] == pytest.approx(v, abs=1e-6), n


def test_joint_space_selection_picks_a_ridge_that_extrapolates_better() -> None:
    """One placement, noisy joints, small true errors: the free fit bends poorly observed
    errors to the placement; held-out regions show it, and the ridge chosen predicts another
    placement (never seen by the choice) far better."""
    rng = np.random.default_rng(3)
    names = list(calibrate_constraints(simulate({}, n_per_socket=3)).errors)
    truth = {
        n: float(rng.normal(scale=2e-4 if n.startswith(("dtheta", "dalpha", "dbeta")) else 0.2))
        for n in names
    }
    train = _one_placement(truth, [0.3, -0.6, 1.2, 0.2, 0.8, 0.1], 10, 2e-3, seed=0)
    other = _one_placement(truth, [-0.9, -0.2, 0.7, -0.4, 0.6, 0.3], 10, 2e-3, seed=100)
    sel = select_setting(train, SETTINGS, folds="joint-space", seeds=(0, 1))
    assert sel.chosen == "ridge 3 mm"

    def spread(setting: dict[str, Any]) -> float:
        res = calibrate_constraints(train, **setting)
        return mukca_spread_mm(res.predict_base_mm(other.joints_rad), other.socket_index)

    assert spread(SETTINGS["ridge 3 mm"]) < 0.5 * spread(SETTINGS["plain"])


def test_selection_validates_its_inputs() -> None:
    session = simulate({}, n_per_socket=3)
    with pytest.raises(InputError) as err:
        select_setting(session, SETTINGS, n_folds=3)
    assert err.value.field == "n_folds" and "fewer folds" in err.value.reason
    with pytest.raises(InputError) as err:
        select_setting(session, SETTINGS, folds="leave-one-out", n_folds=2)  # type: ignore[arg-type]
    assert err.value.field == "folds"
    with pytest.raises(InputError) as err:
        select_setting(session, {}, n_folds=2)
    assert err.value.field == "settings"


def test_multical_calibrate_takes_a_point_constraint_session(
    tmp_path: Path, identified: list[str]
) -> None:
    """``multical calibrate`` on a session/2 document with a constraints block: the setting
    chosen by cross-validation (the free fit, noise-free), the truth recovered in the
    written result, the identifiable set and each placement's spread printed."""
    from multical.cli.main import main

    rng = np.random.default_rng(11)
    truth = {
        n: float(rng.normal(scale=1e-3 if n.startswith(("dtheta", "dalpha", "dbeta")) else 0.5))
        for n in identified
    }
    path = tmp_path / "constraints.json"
    path.write_text(json.dumps(simulate(truth, n_per_socket=6).to_dict()))
    out = tmp_path / "result.json"
    assert main(["calibrate", str(path), "-o", str(out), "--placements", "a,b,c"]) == 0
    doc = json.loads(out.read_text())
    assert doc["format"] == "multical.constraints-result/1" and doc["ridge_mm"] is None
    # the file's errors: mm, angles in degrees
    errors = {e["name"]: np.deg2rad(e["value"]) if e["unit"] == "deg" else e["value"]
              for e in doc["errors"]}  # fmt: skip
    for n, v in truth.items():
        assert errors[n] == pytest.approx(v, abs=1e-6), n
    assert main(["calibrate", str(path), "--ridge-mm", "5", "-o", str(out)]) == 0
    assert json.loads(out.read_text())["ridge_mm"] == 5.0
    assert main(["calibrate", str(path), "--model", "compliant"]) == 2  # geometric only
