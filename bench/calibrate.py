"""Benchmark: the 40-configuration Staubli TX90 identification against textbook SciPy.

Contender: ``multical.calibrate(session)`` (the whole call: initial frame, rank analysis,
solve, covariance, observability). Baseline: the paper's Eq. 10 solved as it would be from
the textbook, ``scipy.optimize.least_squares`` on

    r(x) = T(x) p_ij^W - f(q_ij, e),   x = (e (21 default MDH errors), rotation vector, t)

with a numeric Jacobian (``jac='2-point'``), methods 'trf' (SciPy's default) and 'lm', the
residual built on the library's vectorised ``fk_tcp``, started where our solver starts (e = 0,
Kabsch pose of the nominal TCP onto the measured points), tolerances 1e-12 so that it
reaches the optimum. Both get the same sessions: 5 mounting positions x 8 readings, sensor
noise 3 um, one session per seed.

Same answer: for every session the TCP predictions of the two calibrated models over 100
whole-workspace configurations must agree to < 1e-6 mm and the parameter vectors (errors,
rotation vector, translation; mm and rad) to ~1e-7; both costs are evaluated with the
baseline's residual, so if they disagree the lower cost says which one is better.

Also today's code (``bench/baseline.py``: the library at its pinned commit, loaded from the git
object store) on the same sessions (made by its own simulator from the same seeds, checked
equal), interleaved in the same rounds: ``calibrate`` and ``solve`` against today's, answers
identical to 1e-9 mm (device pose and TCP predictions); the goal is ``calibrate`` <= 0.5 ms.

Run: ``.venv/bin/python bench/calibrate.py [--quick]`` (or everything via ``bench/run.py``).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
from _harness import console, fmt_ratio, openblas, run_rounds
from baseline import BASELINE_COMMIT
from baseline import load as load_baseline
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

import multical
from multical.identify.parameters import default_error_mask, error_names
from multical.kinematics.mdh import fk_tcp
from multical.kinematics.transforms import kabsch
from multical.measurement.session import Session
from multical.simulate import SimulationNoise, simulate_session, workspace_configurations

SEEDS = tuple(range(10))
ROUNDS = 40
QUICK_SEEDS = tuple(range(3))
QUICK_ROUNDS = 3
TOL = 1e-12
PREDICTION_TOL_MM = 1e-6
PARAMETER_TOL = 1e-7
TARGET_SPEEDUP = 50.0
TARGET_OURS_MS = 0.5
SAME_AS_TODAY_MM = 1e-9


def make_sessions(seeds: tuple[int, ...]) -> list[Session]:
    """One simulated 40-reading TX90 session per seed."""
    return [
        simulate_session(per_position=8, seed=s, noise=SimulationNoise(sensor_mm=0.003))[0]
        for s in seeds
    ]


class Eq10:
    """The baseline's problem: Eq. 10 over x = (e, rotation vector of R_base_W, t_base_W)."""

    def __init__(self, session: Session) -> None:
        self.p_W = session.p_W_mm
        self.q = session.joints_rad
        self.mdh0 = session.tcp_mdh
        self.sel = np.flatnonzero(default_error_mask(self.mdh0).ravel())
        self.k = len(self.sel)
        self.calls = 0

    def mdh(self, e: np.ndarray) -> np.ndarray:
        m = self.mdh0.ravel().copy()
        m[self.sel] += e
        return m.reshape(self.mdh0.shape)

    def residual(self, x: np.ndarray) -> np.ndarray:
        self.calls += 1
        k = self.k
        R = Rotation.from_rotvec(x[k : k + 3]).as_matrix()
        return (self.p_W @ R.T + x[k + 3 :] - fk_tcp(self.mdh(x[:k]), self.q)).ravel()

    def x0(self) -> np.ndarray:
        T = kabsch(self.p_W, fk_tcp(self.mdh0, self.q))  # T_base_W
        return np.concatenate(
            [np.zeros(self.k), Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3]]
        )

    def cost(self, x: np.ndarray) -> float:
        r = self.residual(x)
        return 0.5 * float(r @ r)


def _elementary(n: int, kind: str, value: np.ndarray | float) -> np.ndarray:
    """(n, 4, 4) elementary transform: rotation about or translation along x, y or z."""
    v = np.broadcast_to(np.asarray(value, dtype=float), (n,))
    T = np.zeros((n, 4, 4))
    T[:, range(4), range(4)] = 1.0
    axis = "xyz".index(kind[1])
    if kind[0] == "T":
        T[:, axis, 3] = v
    else:
        i, j = [a for a in range(3) if a != axis]
        c, s = np.cos(v), np.sin(v)
        sign = -1.0 if axis == 1 else 1.0  # Ry: [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        T[:, i, i], T[:, j, j] = c, c
        T[:, i, j], T[:, j, i] = -sign * s, sign * s
    return T


def textbook_fk_tcp(mdh: np.ndarray, q: np.ndarray) -> np.ndarray:
    """FK as the convention reads: per link Rz(theta + q) Tz(d) Tx(a) Rx(alpha) Ry(beta),
    five elementary (n, 4, 4) matrices multiplied in turn, vectorised over configurations."""
    n = len(q)
    T = np.broadcast_to(np.eye(4), (n, 4, 4))
    for i, (theta, d, a, alpha, beta) in enumerate(mdh):
        T = T @ _elementary(n, "Rz", theta + q[:, i]) @ _elementary(n, "Tz", d)
        T = T @ _elementary(n, "Tx", a) @ _elementary(n, "Rx", alpha) @ _elementary(n, "Ry", beta)
    return T[:, :3, 3]


def plain_lm(session: Session) -> np.ndarray:
    """A plain analytic-Jacobian numpy Levenberg-Marquardt of Eq. 10 (the issue's yardstick:
    "a plain analytic-Jacobian numpy LM reaches about 20x"): the library's FK and analytic
    Jacobian, a fresh Jacobian every iteration, np.linalg.solve, Marquardt damping, no report.
    Starts where the others start (e = 0, Kabsch pose). Returns (errors, rotvec, t)."""
    from multical.kinematics.mdh import tcp_jacobian
    from multical.kinematics.transforms import exp_so3, skew

    prob = Eq10(session)
    k, p_W, q = prob.k, prob.p_W, prob.q
    T = kabsch(p_W, fk_tcp(prob.mdh0, q))
    e, R, t = np.zeros(k), T[:3, :3], T[:3, 3]

    def evaluate(e: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tcp, Jm = tcp_jacobian(prob.mdh(e), q)
        w = p_W @ R.T
        r = (tcp - w - t).ravel()
        Jp = np.concatenate([skew(w), np.broadcast_to(-np.eye(3), (len(q), 3, 3))], axis=2)
        return r, np.concatenate([Jm[:, :, prob.sel], Jp], axis=2).reshape(len(r), k + 6)

    r, J = evaluate(e, R, t)
    lam = 1e-3
    for _ in range(100):
        A, g = J.T @ J, J.T @ r
        delta = -np.linalg.solve(A + lam * np.diag(np.diag(A)), g)
        e_t, R_t, t_t = e + delta[:k], exp_so3(delta[k : k + 3]) @ R, t + delta[k + 3 :]
        r_t, J_t = evaluate(e_t, R_t, t_t)
        if r_t @ r_t < r @ r:
            e, R, t, r, J, lam = e_t, R_t, t_t, r_t, J_t, lam / 10
            if np.max(np.abs(delta)) < 1e-10:
                break
        else:
            lam *= 10
    return np.concatenate([e, Rotation.from_matrix(R).as_rotvec(), t])


class Eq10TextbookFK(Eq10):
    """The same problem with a textbook FK in the residual (what a first implementation has)."""

    def residual(self, x: np.ndarray) -> np.ndarray:
        self.calls += 1
        k = self.k
        R = Rotation.from_rotvec(x[k : k + 3]).as_matrix()
        return (self.p_W @ R.T + x[k + 3 :] - textbook_fk_tcp(self.mdh(x[:k]), self.q)).ravel()


def solve_baseline(
    session: Session, method: str, problem: type[Eq10] | None = None
) -> tuple[Eq10, Any]:
    prob = (problem or Eq10)(session)
    sol = least_squares(
        prob.residual, prob.x0(), jac="2-point", method=method, ftol=TOL, xtol=TOL, gtol=TOL
    )
    return prob, sol


def ours_vector(result: multical.CalibrationResult, k: int) -> np.ndarray:
    """Our solution in the baseline's parameters: (errors, rotation vector, translation)."""
    R, t = result.T_base_W[:3, :3], result.T_base_W[:3, 3]
    return np.concatenate([result.x[:k], Rotation.from_matrix(R).as_rotvec(), t])


def our_counts(session: Session) -> dict[str, Any]:
    """FK / Jacobian evaluations of our solver and its start (not part of the public API)."""
    try:
        from multical.identify.parameters import POSE_NAMES
        from multical.identify.solver import solve

        mask = default_error_mask(session.tcp_mdh).ravel()
        names = [n for n, m in zip(error_names(session.robot.n_joints), mask, strict=True) if m]
        out = solve(
            session.tcp_mdh,
            mask,
            session.joints_rad,
            session.p_W_mm,
            session.position_index,
            [*names, *POSE_NAMES],
        )
        return {
            "n_fk": out.n_fk,
            "n_jacobian": out.n_jacobian,
            "T_initial": out.T_initial,
            "errors": out.errors,
        }
    except Exception as exc:  # the solver's internals may change under us: report, don't fail
        console.print(f"[yellow]our solver's evaluation counts are unavailable: {exc!r}")
        return {"n_fk": None, "n_jacobian": None, "T_initial": None, "errors": None}


def _our_ftol() -> float | None:
    try:
        from multical.identify.options import SolverOptions

        v = getattr(SolverOptions(), "ftol", None)
        return None if v is None else float(v)
    except Exception:
        return None


def check_session(seed: int, session: Session, q_check: np.ndarray) -> dict[str, Any]:
    """Solve once with each solver and compare the answers (untimed)."""
    res = multical.calibrate(session)
    counts = our_counts(session)
    k = len(res.names) - 6
    if counts["errors"] is not None and not np.allclose(
        counts["errors"], res.x[:k], rtol=0, atol=1e-12
    ):
        # solve() with default options no longer is what calibrate() runs: counts would mislead
        console.print(f"[yellow]seed {seed}: solve() differs from calibrate(); counts dropped")
        counts = {"n_fk": None, "n_jacobian": None, "T_initial": None, "errors": None}
    row: dict[str, Any] = {
        "seed": seed,
        "ours_iterations": res.iterations,
        "ours_success": bool(res.success),
        "ours_message": res.message,
        "ours_n_fk": counts["n_fk"],
        "ours_n_jacobian": counts["n_jacobian"],
    }
    pred_ours = fk_tcp(res.tcp_mdh, q_check)
    for method in ("trf", "lm"):
        prob, sol = solve_baseline(session, method)
        calls = prob.calls
        x_ours = ours_vector(res, prob.k)
        if counts["T_initial"] is not None:
            T0 = kabsch(prob.p_W, fk_tcp(prob.mdh0, prob.q))
            row["same_start"] = float(np.max(np.abs(T0 - counts["T_initial"])))
        names_ok = list(res.names[: prob.k]) == [
            error_names(session.robot.n_joints)[i] for i in prob.sel
        ]
        dx = np.abs(sol.x - x_ours)
        row[method] = {
            "residual_calls": calls,
            "nfev": int(sol.nfev),
            # 'lm' does not report njev; each 2-point Jacobian costs one call per unknown
            "njev": int(sol.njev) if sol.njev is not None else (calls - sol.nfev) // sol.x.size,
            "status": int(sol.status),
            "message": sol.message,
            "pred_diff_mm": float(
                np.max(np.abs(fk_tcp(prob.mdh(sol.x[: prob.k]), q_check) - pred_ours))
            ),
            "param_diff": float(dx.max()),
            "errors_diff": float(dx[: prob.k].max()),
            "rotvec_diff_rad": float(dx[prob.k : prob.k + 3].max()),
            "t_diff_mm": float(dx[prob.k + 3 :].max()),
            "cost_baseline": prob.cost(sol.x),
            "cost_ours": prob.cost(x_ours),
            "names_match": names_ok,
        }
        d = row[method]
        d["agree"] = bool(
            d["pred_diff_mm"] < PREDICTION_TOL_MM and d["param_diff"] < PARAMETER_TOL and names_ok
        )
        # Which optimum is lower; differences ~1e-11 relative are the cost's round-off floor.
        d["lower_cost"] = "ours" if d["cost_ours"] < d["cost_baseline"] else method
    prob, sol = solve_baseline(session, "trf", Eq10TextbookFK)
    row["trf_textbook_fk"] = {
        "pred_diff_mm": float(
            np.max(np.abs(fk_tcp(prob.mdh(sol.x[: prob.k]), q_check) - pred_ours))
        ),
        "fk_diff_mm": float(
            np.max(np.abs(textbook_fk_tcp(prob.mdh0, prob.q) - fk_tcp(prob.mdh0, prob.q)))
        ),
    }
    row["trf_textbook_fk"]["agree"] = bool(
        row["trf_textbook_fk"]["pred_diff_mm"] < PREDICTION_TOL_MM
    )
    row["ours_cost_reported"] = float(res.cost)
    return row


def baseline_sessions(
    seeds: tuple[int, ...], sessions: list[Session], commit: str = BASELINE_COMMIT
) -> list[Any]:
    """The same sessions as the library's own objects at ``commit`` (its calibrate checks the
    type)."""
    sim = load_baseline("simulate", commit)
    out = [
        sim.simulate_session(per_position=8, seed=s, noise=sim.SimulationNoise(sensor_mm=0.003))[0]
        for s in seeds
    ]
    for ours, theirs in zip(sessions, out, strict=True):
        assert np.array_equal(ours.p_W_mm, theirs.p_W_mm), "simulators diverged: not an A/B"
        assert np.array_equal(ours.joints_rad, theirs.joints_rad), "simulators diverged"
    return out


def baseline_solve_only(base: Any, session: Any) -> object:
    """Today's identification alone (``identify.solver.solve``), as ``solve_only`` below."""
    mask = base.parameters.default_error_mask(session.tcp_mdh).ravel()
    n_joints = session.robot.n_joints
    names = [n for n, m in zip(base.parameters.error_names(n_joints), mask, strict=True) if m]
    return base.solver.solve(
        session.tcp_mdh,
        mask,
        session.joints_rad,
        session.p_W_mm,
        session.position_index,
        [*names, *base.parameters.POSE_NAMES],
    )


def same_as_today(
    sessions: list[Session],
    base_sessions: list[Any],
    q_check: np.ndarray,
    commit: str = BASELINE_COMMIT,
) -> dict[str, float]:
    """Largest difference between our and the library's calibration at ``commit`` (untimed):
    device pose (mm and rotation entries) and TCP predictions over the check configurations,
    mm."""
    base = load_baseline("identify.calibrate", commit)
    d_pose = d_tcp = 0.0
    for ours, theirs in zip(sessions, base_sessions, strict=True):
        a, b = multical.calibrate(ours), base.calibrate(theirs)
        d_pose = max(d_pose, float(np.max(np.abs(a.T_base_W - b.T_base_W))))
        d_tcp = max(
            d_tcp, float(np.max(np.abs(fk_tcp(a.tcp_mdh, q_check) - fk_tcp(b.tcp_mdh, q_check))))
        )
    return {"T_base_W": d_pose, "tcp_mm": d_tcp}


def our_solve_only(session: Session) -> object:
    """The identification alone (what least_squares returns), without calibrate()'s report."""
    from multical.identify.parameters import POSE_NAMES
    from multical.identify.solver import solve

    mask = default_error_mask(session.tcp_mdh).ravel()
    names = [n for n, m in zip(error_names(session.robot.n_joints), mask, strict=True) if m]
    return solve(
        session.tcp_mdh,
        mask,
        session.joints_rad,
        session.p_W_mm,
        session.position_index,
        [*names, *POSE_NAMES],
    )


def today_contenders(base_calibrate: Any, base: Any, solve_only: Any) -> dict[str, Any]:
    """Ours and today's calibrate and solve; a case is (our session, today's copy of it)."""
    return {
        "ours": lambda c: multical.calibrate(c[0]),
        "ours_solve": lambda c: solve_only(c[0]),
        "today": lambda c: base_calibrate(c[1]),
        "today_solve": lambda c: baseline_solve_only(base, c[1]),
    }


def main_today(rounds: int, progress: bool = True, also: tuple[str, ...] = ()) -> dict[str, Any]:
    """Only ours against today's code (no least_squares baselines): many cheap rounds, which a
    busy machine needs for a stable ratio of two ~1 ms calls, timed as the thread's CPU time
    with BLAS on one thread (wall time on a machine loaded ~10x its cores mostly measures the
    wait for a core). ``also``: more commits timed in the same rounds (``at_<commit>``: its
    calibrate)."""
    sessions = make_sessions(SEEDS)
    base_sessions = baseline_sessions(SEEDS, sessions)
    other_sessions = {c: baseline_sessions(SEEDS, sessions, c) for c in also}

    class _Base:
        parameters = load_baseline("identify.parameters")
        solver = load_baseline("identify.solver")

    contenders = today_contenders(
        load_baseline("identify.calibrate").calibrate, _Base, our_solve_only
    )
    for i, commit in enumerate(also):
        calibrate_at = load_baseline("identify.calibrate", commit).calibrate
        contenders[f"at_{commit[:9]}"] = lambda c, f=calibrate_at, i=i: f(c[2 + i])
    cases = [
        (ours, today, *(other_sessions[c][j] for c in also))
        for j, (ours, today) in enumerate(zip(sessions, base_sessions, strict=True))
    ]
    with openblas.limit(1):  # all single-threaded, so the thread's CPU time is the cost
        timing = run_rounds(
            contenders,
            cases,
            rounds,
            label="calibrate vs today",
            progress=progress,
            clock=time.thread_time_ns,
        )
    q_check = workspace_configurations(sessions[0].robot, 100, np.random.default_rng(7))
    diff = same_as_today(sessions, base_sessions, q_check)
    over = {
        "calibrate": timing.ratio("today", "ours"),
        "solve": timing.ratio("today_solve", "ours_solve"),
    }
    same_as = {}
    for commit in also:
        name = f"at_{commit[:9]}"
        over[f"calibrate at {commit[:9]}"] = timing.ratio("today", name)
        over[f"ours over {commit[:9]}"] = timing.ratio(name, "ours")
        same_as[commit[:9]] = same_as_today(sessions, other_sessions[commit], q_check, commit)
    return {
        "rounds": rounds,
        "sessions": len(sessions),
        "ms": {n: timing.median_ms(n) for n in contenders},
        "over_today": over,
        "baseline_commit": BASELINE_COMMIT,
        "same_as_today": diff,
        "same_as_today_ok": max(diff.values()) < SAME_AS_TODAY_MM,
        "same_as": same_as,
    }


def print_today(res: dict[str, Any]) -> None:
    print(
        f"TX90 identification against today's code: {res['sessions']} sessions, "
        f"{res['rounds']} interleaved rounds"
    )
    for name, ms in res["ms"].items():
        print(f"  {name:12s} {ms:8.3f} ms CPU per call (median over rounds)")
    print(f"  ratios (today's = {res['baseline_commit'][:9]}):")
    for name, r in res["over_today"].items():
        print(f"    {name}: {fmt_ratio(r)}")
    d = res["same_as_today"]
    print(
        f"  vs today: max |dT_base_W| {d['T_base_W']:.1e}, max |dTCP| {d['tcp_mm']:.1e} mm "
        f"(< {SAME_AS_TODAY_MM:g}: {res['same_as_today_ok']})"
    )
    for commit, d in res.get("same_as", {}).items():
        print(
            f"  vs {commit}: max |dT_base_W| {d['T_base_W']:.1e}, max |dTCP| {d['tcp_mm']:.1e} mm"
        )


def main(quick: bool = False, rounds: int | None = None, progress: bool = True) -> dict[str, Any]:
    seeds = QUICK_SEEDS if quick else SEEDS
    rounds = rounds or (QUICK_ROUNDS if quick else ROUNDS)
    sessions = make_sessions(seeds)
    base_sessions = baseline_sessions(seeds, sessions)
    base_calibrate = load_baseline("identify.calibrate").calibrate

    class _Base:  # today's modules, looked up once
        parameters = load_baseline("identify.parameters")
        solver = load_baseline("identify.solver")

    robot = sessions[0].robot
    q_check = workspace_configurations(robot, 100, np.random.default_rng(7))

    checks = [check_session(s, ses, q_check) for s, ses in zip(seeds, sessions, strict=True)]

    def solve_only(session: Session) -> object:
        """The identification alone (what least_squares returns), without calibrate()'s report."""
        from multical.identify.parameters import POSE_NAMES
        from multical.identify.solver import solve

        mask = default_error_mask(session.tcp_mdh).ravel()
        names = [n for n, m in zip(error_names(session.robot.n_joints), mask, strict=True) if m]
        return solve(
            session.tcp_mdh,
            mask,
            session.joints_rad,
            session.p_W_mm,
            session.position_index,
            [*names, *POSE_NAMES],
        )

    # A case is (our session, today's copy of it); each contender takes its own.
    contenders = today_contenders(base_calibrate, _Base, solve_only)
    contenders.update(
        {
            "plain_lm": lambda c: plain_lm(c[0]),
            "trf": lambda c: solve_baseline(c[0], "trf"),
            "lm": lambda c: solve_baseline(c[0], "lm"),
            "trf_textbook_fk": lambda c: solve_baseline(c[0], "trf", Eq10TextbookFK),
        }
    )
    cases = list(zip(sessions, base_sessions, strict=True))
    timing = run_rounds(contenders, cases, rounds, label="calibrate", progress=progress)
    today_diff = same_as_today(sessions, base_sessions, q_check)

    def med(key: str, method: str | None = None) -> float:
        vals = [(c[method][key] if method else c[key]) for c in checks]
        vals = [v for v in vals if v is not None]
        return float(np.median(vals)) if vals else float("nan")

    out: dict[str, Any] = {
        "sessions": len(sessions),
        "seeds": list(seeds),
        "readings": sessions[0].n_readings,
        "unknowns": int(default_error_mask(sessions[0].tcp_mdh).sum()) + 6,
        "rounds": rounds,
        "ms": {n: timing.median_ms(n) for n in contenders},
        "ms_per_session": {n: np.median(timing.times[n], axis=0) * 1e3 for n in contenders},
        # share of calls > 3x their session's median: the machine's noise, made visible
        "slow_calls": {
            n: float(np.mean(timing.times[n] > 3 * np.median(timing.times[n], axis=0)))
            for n in contenders
        },
        "ms_mean": {n: float(timing.times[n].mean() * 1e3) for n in contenders},
        "speedup": {m: timing.ratio(m, "ours") for m in ("trf", "lm", "trf_textbook_fk")},
        "speedup_solve_only": {m: timing.ratio(m, "ours_solve") for m in ("trf", "lm")},
        "over_today": {
            "calibrate": timing.ratio("today", "ours"),
            "solve": timing.ratio("today_solve", "ours_solve"),
        },
        "baseline_commit": BASELINE_COMMIT,
        "same_as_today": today_diff,
        "same_as_today_ok": max(today_diff.values()) < SAME_AS_TODAY_MM,
        "speedup_plain_lm": {
            m: timing.ratio(m, "plain_lm") for m in ("trf", "lm", "trf_textbook_fk")
        },
        "textbook_fk_agree": all(c["trf_textbook_fk"]["agree"] for c in checks),
        "textbook_fk_max_pred_diff_mm": max(c["trf_textbook_fk"]["pred_diff_mm"] for c in checks),
        "checks": checks,
        "agree": all(c[m]["agree"] for c in checks for m in ("trf", "lm")),
        "max_pred_diff_mm": {m: max(c[m]["pred_diff_mm"] for c in checks) for m in ("trf", "lm")},
        "max_param_diff": {m: max(c[m]["param_diff"] for c in checks) for m in ("trf", "lm")},
        "median_residual_calls": {m: med("residual_calls", m) for m in ("trf", "lm")},
        "median_nfev": {m: med("nfev", m) for m in ("trf", "lm")},
        "median_njev": {m: med("njev", m) for m in ("trf", "lm")},
        "ours_all_success": all(c["ours_success"] for c in checks),
        "ours_ftol": _our_ftol(),
        "max_start_diff": max((c.get("same_start", float("nan")) for c in checks), default=None),
        "ours_median_iterations": med("ours_iterations"),
        "ours_median_n_fk": med("ours_n_fk"),
        "ours_median_n_jacobian": med("ours_n_jacobian"),
        "targets": {"speedup": TARGET_SPEEDUP, "ours_ms": TARGET_OURS_MS},
    }
    return out


def print_report(res: dict[str, Any]) -> None:
    print(
        f"TX90 identification: {res['sessions']} sessions x {res['readings']} readings, "
        f"{res['unknowns']} unknowns, {res['rounds']} interleaved rounds"
    )
    for name, ms in res["ms"].items():
        print(f"  {name:5s} {ms:8.3f} ms per solve (median over rounds)")
    for m, r in res["speedup"].items():  # trf_textbook_fk: same problem, textbook FK
        print(f"  speed-up over {m}: {fmt_ratio(r)}  (median, 10-90 % of per-round ratios)")
    print("  agreement per session (max |dTCP| mm over 100 workspace configs; max |dx|):")
    for c in res["checks"]:
        parts = []
        for m in ("trf", "lm"):
            d = c[m]
            parts.append(
                f"{m}: dTCP {d['pred_diff_mm']:.1e} dx {d['param_diff']:.1e} "
                f"calls {d['residual_calls']} {'ok' if d['agree'] else 'DISAGREE'}"
            )
        print(f"    seed {c['seed']}: " + " | ".join(parts) + f" | ours it {c['ours_iterations']}")
    print(f"  all agree: {res['agree']}")
    for name, r in res["over_today"].items():
        print(f"  {name} over today's ({res['baseline_commit'][:9]}): {fmt_ratio(r)}")
    d = res["same_as_today"]
    print(
        f"  vs today: max |dT_base_W| {d['T_base_W']:.1e}, max |dTCP| {d['tcp_mm']:.1e} mm "
        f"(< {SAME_AS_TODAY_MM:g}: {res['same_as_today_ok']})"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 sessions, 3 rounds (smoke run)")
    ap.add_argument("--rounds", type=int, default=None)
    ap.add_argument(
        "--today-only", action="store_true", help="only ours vs today's code (200 rounds)"
    )
    ap.add_argument(
        "--also",
        action="append",
        default=[],
        metavar="COMMIT",
        help="with --today-only: also time the library at COMMIT in the same rounds (repeatable)",
    )
    args = ap.parse_args()
    if args.today_only:
        print_today(main_today(args.rounds or 200, also=tuple(args.also)))
    else:
        print_report(main(quick=args.quick, rounds=args.rounds))
