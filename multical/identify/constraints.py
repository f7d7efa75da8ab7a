"""Identification from point constraints over several placements: MDH errors, tool, fixtures.

Model, per reading i with the ball in socket s_i of the fixture at placement j_i::

    r_i = FK(q_i, e) p_N - (c_j + x_s u_j)               (mm, in MDH frame 0)

``FK(q, e) p_N`` is the ball centre: MDH frame N of the nominal table plus the errors e, with
the ball's offset ``p_N`` in frame N (three unknowns, shared by all placements); ``c_j`` is
the point ``x = 0`` of placement j's socket line and ``u_j`` its unit direction (five unknowns
per placement: the fixture's roll about the line moves no socket and is no parameter); ``x_s``
is the socket's known position along the line (:mod:`multical.measurement.constraints`). The
direction is updated on the sphere, ``u <- normalise(u + B(u) delta)``, ``B(u)`` (3, 2) an
orthonormal basis of its tangent plane.

Identifiable set: from the structure, as for tracker points (:func:`analyse` on the design
Jacobian at the nominal model over all 5N errors): the placements and the tool come first and
are never dropped, then the default minimal errors, then the rest. With every placement free,
a rigid motion of the base is invisible (theta_1, d_1 and their kin go), and with the tool
free link N's parameters are taken up by it; a tool within ``MIN_LEVER_MM`` of the last joint
axis is judged on it.

Options: ``ridge_mm`` adds ``sum (e_j s_j / ridge_mm)^2`` to the cost (s_j: 1 for mm, the
ANGLE_SCALE_MM arc for angles): an error of ridge_mm costs as much as a reading 1 mm off, so
poorly excited errors stay near nominal. ``robust="huber"`` reweights each reading's 3-D
residual norm by IRLS with ``c = huber_k * median |r_i| / 1.538``, as for tracker points.

Score: :func:`mukca_spread_mm`, MUKCa's evaluation metric (per socket the mean distance of
the predicted ball centres from their centroid, averaged over the sockets weighted by count).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from multical.identify.identifiability import Identifiability, analyse
from multical.identify.levenberg import levenberg_marquardt
from multical.identify.parameters import ANGLE_SCALE_MM, default_error_mask, error_names
from multical.identify.tracker import CHI3_MEDIAN, HUBER_K, MIN_LEVER_MM, RobustReport
from multical.identify.tracker import target_in_base_mm as ball_in_base_mm
from multical.kinematics.mdh import chain, jacobian_from_chain
from multical.measurement.constraints import ConstraintSession
from multical.measurement.errors import InputError
from multical.robots.model import Robot

Array = NDArray[np.float64]
Robust = Literal["none", "huber"]
TOOL_NAMES = ("tool_x", "tool_y", "tool_z")
RESULT_FORMAT = "multical.constraints-result/1"

__all__ = ["ConstraintResult", "ball_in_base_mm", "calibrate_constraints", "mukca_spread_mm"]


def mukca_spread_mm(ball_base_mm: Array, socket_index: NDArray[np.int64]) -> float:
    """MUKCa's metric: per socket, the mean distance of the ball centres ``ball_base_mm``
    (n, 3) mm of that socket's readings from their centroid, averaged over the sockets weighted
    by their counts (= the mean over all readings). One placement's readings; no outliers
    removed."""
    p = np.asarray(ball_base_mm, dtype=float)
    s = np.asarray(socket_index)
    d = np.empty(len(p))
    for k in np.unique(s):
        rows = s == k
        d[rows] = np.linalg.norm(p[rows] - p[rows].mean(axis=0), axis=1)
    return float(d.mean())


def tangent_basis(u: Array) -> Array:
    """(3, 2) orthonormal basis of the plane normal to the unit vector u (3,): b1 = a - (a.u)u
    normalised (a = x, or y where u is near x), then u x b1. On floats, not numpy's cross: it
    is called for every placement at every step, and np.cross on one (3,) vector cost a
    third of a point-constraint cross-validation's time."""
    ux, uy, uz = float(u[0]), float(u[1]), float(u[2])
    if abs(ux) < 0.9:  # a = x
        bx, by, bz = 1.0 - ux * ux, -ux * uy, -ux * uz
    else:  # a = y
        bx, by, bz = -uy * ux, 1.0 - uy * uy, -uy * uz
    n = math.sqrt(bx * bx + by * by + bz * bz)
    bx, by, bz = bx / n, by / n, bz / n
    return np.array([[bx, uy * bz - uz * by], [by, uz * bx - ux * bz], [bz, ux * by - uy * bx]])


@dataclass(frozen=True)
class _State:
    e: Array  # (k,) selected MDH errors, mm / rad
    p: Array  # (3,) ball in frame N, mm
    c: Array  # (P, 3) point x = 0 of each placement's socket line, base frame, mm
    u: Array  # (P, 3) unit direction of each socket line, base frame


class _Model:
    """Fixed data of one identification: residual and Jacobian of a state."""

    def __init__(self, session: ConstraintSession, sel: NDArray[np.int64]) -> None:
        self.mdh0 = np.asarray(session.robot.mdh, dtype=float)
        self.N = self.mdh0.shape[0]
        self.sel = sel
        self.q = np.hstack([session.joints_rad, np.zeros((session.n_readings, 1))])
        self.n = session.n_readings
        self.P = len(session.placements)
        self.place = session.placement_index
        self.x = session.sockets_x_mm[session.socket_index]  # (n,) mm along the line
        self.n_x = len(sel) + 3 + 5 * self.P

    def kinematics(self, e: Array, p: Array) -> tuple[Array, Array, Array]:
        """Ball in the base (n, 3), its error Jacobian (n, 3, k), rotation of frame N (n, 3, 3)."""
        mdh = self.mdh0.ravel().copy()
        mdh[self.sel] += e
        tool = [math.atan2(p[1], p[0]), p[2], math.hypot(p[0], p[1]), 0.0, 0.0]
        ch = chain(np.vstack([mdh.reshape(self.N, 5), tool]), self.q)
        Je = np.transpose(jacobian_from_chain(ch)[self.sel], (2, 1, 0))
        RN = np.transpose(ch.frames[self.N, :, :, :3], (1, 0, 2))
        return ch.tcp_base, Je, RN

    def evaluate(self, s: _State) -> tuple[Array, Array]:
        """Residual (n, 3) and Jacobian (n, 3, n_x) over (e, p, then per placement c, delta)."""
        f, Je, RN = self.kinematics(s.e, s.p)
        r = f - (s.c[self.place] + self.x[:, None] * s.u[self.place])
        k = len(self.sel)
        J = np.zeros((self.n, 3, self.n_x))
        J[:, :, :k] = Je
        J[:, :, k : k + 3] = RN
        for j in range(self.P):  # a handful of placements, each vectorised over its readings
            rows = self.place == j
            o = k + 3 + 5 * j
            J[rows, :, o : o + 3] = -np.eye(3)
            J[rows, :, o + 3 : o + 5] = -self.x[rows, None, None] * tangent_basis(s.u[j])
        return r, J

    def design(self, s: _State) -> Array:
        """(n, 3, k + 3 + 6P) the design Jacobian of the noise-free problem, for the rank
        analysis: each placement moves its balls as a rigid body (translation, then a
        rotation about c_j of the point ``f_i - c_j``), so a rigid motion of the whole base is
        exactly a placement motion whatever the nominal residual. Its roll about the socket
        line moves only the residual: a weak direction of placement columns, never dropped."""
        f, Je, RN = self.kinematics(s.e, s.p)
        k = len(self.sel)
        J = np.zeros((self.n, 3, k + 3 + 6 * self.P))
        J[:, :, :k] = Je
        J[:, :, k : k + 3] = RN
        w = f - s.c[self.place]
        skew = np.zeros((self.n, 3, 3))  # -[omega]_x w = [w]_x omega
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
        for j in range(self.P):
            rows = self.place == j
            o = k + 3 + 6 * j
            J[rows, :, o : o + 3] = -np.eye(3)
            J[rows, :, o + 3 : o + 6] = -skew[rows]
        return J


def _retract(s: _State, dx: Array, k: int) -> _State:
    P = len(s.c)
    blocks = dx[k + 3 :].reshape(P, 5)
    u = s.u + np.stack([tangent_basis(s.u[j]) @ blocks[j, 3:] for j in range(P)])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return _State(s.e + dx[:k], s.p + dx[k : k + 3], s.c + blocks[:, :3], u)


def _line_fit(ball: Array, session: ConstraintSession) -> tuple[Array, Array]:
    """Each placement's line (c, u) through its sockets' centroids of the predicted balls."""
    P = len(session.placements)
    c, u = np.zeros((P, 3)), np.zeros((P, 3))
    for j in range(P):
        rows = session.placement_index == j
        socks = np.unique(session.socket_index[rows])
        xs = session.sockets_x_mm[socks]
        cen = np.stack([ball[rows & (session.socket_index == k)].mean(axis=0) for k in socks])
        A = np.stack([np.ones_like(xs), xs], axis=1)
        sol, *_ = np.linalg.lstsq(A, cen, rcond=None)
        c[j], u[j] = sol[0], sol[1] / np.linalg.norm(sol[1])
    return c, u


def _initial_state(model: _Model, session: ConstraintSession, p: Array) -> _State:
    k = len(model.sel)
    f, _, _ = model.kinematics(np.zeros(k), p)
    c, u = _line_fit(f, session)
    return _State(np.zeros(k), np.asarray(p, dtype=float).copy(), c, u)


def _scale(N: int, sel: NDArray[np.int64], P: int) -> Array:
    angle = np.tile([True, False, False, True, True], N)[sel]
    per_place = [1.0, 1.0, 1.0, ANGLE_SCALE_MM, ANGLE_SCALE_MM] * P
    return np.concatenate([np.where(angle, ANGLE_SCALE_MM, 1.0), [1.0] * 3, per_place])


def _names(N: int, sel: NDArray[np.int64], placements: tuple[str, ...]) -> list[str]:
    all_names = error_names(N)
    out = [all_names[j] for j in sel] + list(TOOL_NAMES)
    for name in placements:
        out += [f"{name}_cx", f"{name}_cy", f"{name}_cz", f"{name}_u1", f"{name}_u2"]
    return out


@dataclass
class _Fit:
    state: _State
    residual: Array  # (n, 3) mm, unweighted
    JtJ: Array  # (n_x, n_x) weighted normal matrix (with the ridge), unscaled units
    rss: float  # weighted data cost, mm^2
    iterations: int
    success: bool
    message: str


def _lm(
    model: _Model, s: _State, w: Array, ridge_mm: float | None, scale: Array, max_it: int
) -> _Fit:
    """Levenberg-Marquardt on ``sum w_i |r_i|^2`` (+ the ridge), in scaled unknowns."""
    k = len(model.sel)
    prior = np.zeros(model.n_x)
    if ridge_mm is not None:
        prior[:k] = 1.0 / ridge_mm  # on the scaled errors e * scale
    sw = np.sqrt(w)[:, None]

    def weighted(s: _State) -> tuple[Array, Array, Array]:
        r, J = model.evaluate(s)
        rw = np.concatenate([(r * sw).ravel(), prior[:k] * s.e * scale[:k]])
        Jz = (J * sw[:, :, None]).reshape(3 * model.n, model.n_x) / scale
        return r, rw, np.vstack([Jz, np.diag(prior)[:k]])

    def step(s: _State, z: Array) -> tuple[_State, float]:
        return _retract(s, z / scale, k), float(np.max(np.abs(z)))

    out = levenberg_marquardt(weighted, step, s, max_it)
    s, r, Jz = out.state, out.extra, out.jacobian
    JtJ = (Jz.T @ Jz) * np.outer(scale, scale)  # Jz = J / scale
    rss = float(np.sum(w[:, None] * r**2))
    return _Fit(s, r, JtJ, rss, out.iterations, out.success, out.message)


@dataclass
class ConstraintResult:
    """A calibration from point constraints.

    robot : the calibrated robot; tool_frameN_mm : (3,) identified ball in frame N, mm;
    line_origin_base_mm / line_direction_base : (P, 3) each placement's socket line (the point
    x = 0 and the unit direction) in MDH frame 0; names / std_errors : every unknown (NaN where
    not estimable); errors : {name: value} mm / rad; identified / left_out as for tracker
    points; residual_base_mm : (n, 3).
    """

    robot: Robot
    nominal: Robot
    tool_frameN_mm: Array
    placements: tuple[str, ...]
    line_origin_base_mm: Array
    line_direction_base: Array
    sockets_x_mm: Array
    names: list[str]
    std_errors: Array
    errors: dict[str, float]
    identified: list[str]
    left_out: dict[str, str]
    identifiability: Identifiability
    residual_base_mm: Array
    ridge_mm: float | None
    robust: RobustReport | None
    success: bool
    message: str
    iterations: int
    warnings: list[str] = field(default_factory=list)

    def predict_base_mm(self, q_rad: Array) -> Array:
        """(n, 3) the ball centre in MDH frame 0 for joints q_rad (n, N), mm."""
        return ball_in_base_mm(self.robot.mdh, self.tool_frameN_mm, q_rad)

    def socket_base_mm(self, placement: str, socket: NDArray[np.int64]) -> Array:
        """(n, 3) the fitted positions of sockets ``socket`` (n,) at ``placement``, mm."""
        j = self.placements.index(placement)
        x = self.sockets_x_mm[np.asarray(socket)]
        return self.line_origin_base_mm[j] + x[:, None] * self.line_direction_base[j]

    def to_dict(self) -> dict[str, Any]:
        from multical.identify.tracker import _error_entry

        std = {
            n: (float(v) if np.isfinite(v) else None)
            for n, v in zip(self.names, self.std_errors, strict=True)
        }
        d = np.linalg.norm(self.residual_base_mm, axis=1)
        return {
            "format": RESULT_FORMAT,
            "robot": {"model": self.robot.model, "mdh": self.robot.mdh_rows()},
            "nominal": {"mdh": self.nominal.mdh_rows()},
            "tool_frameN_mm": self.tool_frameN_mm.tolist(),
            "placements": [
                {"name": n, "origin_base_mm": c.tolist(), "direction_base": u.tolist()}
                for n, c, u in zip(
                    self.placements, self.line_origin_base_mm, self.line_direction_base, strict=True
                )
            ],
            "errors": [_error_entry(n, v, std[n]) for n, v in self.errors.items()],
            "identified": self.identified,
            "left_out": self.left_out,
            "residuals": {"rms_mm": float(np.sqrt(np.mean(d**2))), "mean_mm": float(d.mean())},
            "ridge_mm": self.ridge_mm,
            "robust": None if self.robust is None else self.robust.to_dict(),
            "solver": {
                "success": self.success,
                "message": self.message,
                "iterations": self.iterations,
            },
            "warnings": self.warnings,
        }


def _candidates(N: int, parameters: str | list[str]) -> NDArray[np.int64]:
    all_names = error_names(N)
    if parameters in ("all", "default"):  # "default" is narrowed in _structure
        return np.arange(5 * N)
    if isinstance(parameters, str):
        raise InputError("parameters", f"is {parameters!r}; expected 'all', 'default' or names")
    unknown = [p for p in parameters if p not in all_names]
    if unknown:
        raise InputError("parameters", f"unknown error {unknown[0]!r}; names look like 'dtheta2'")
    return np.array(sorted(all_names.index(p) for p in set(parameters)), dtype=np.int64)


def _structure(
    session: ConstraintSession, cand: NDArray[np.int64], minimal: bool
) -> tuple[NDArray[np.int64], Identifiability, dict[str, str]]:
    """The identified errors among ``cand`` (module doc), the analysis, and why each other
    error is held. ``minimal``: only the default minimal errors are candidates."""
    N = session.robot.n_joints
    preferred_all = default_error_mask(session.robot.mdh).ravel()
    if minimal:
        cand = cand[preferred_all[cand]]
    p = np.asarray(session.tool_frameN_mm, dtype=float)
    if math.hypot(p[0], p[1]) < MIN_LEVER_MM:
        p = np.array([0.0, 0.0, p[2]])
    model = _Model(session, cand)
    s0 = _initial_state(model, session, p)
    k = len(cand)
    n_d = k + 3 + 6 * model.P
    names = _names(N, cand, ())
    for name in session.placements:
        names += [f"{name}_{c}" for c in ("cx", "cy", "cz", "rx", "ry", "rz")]
    angle = np.tile([True, False, False, True, True], N)[cand]
    per_place = [1.0, 1.0, 1.0, ANGLE_SCALE_MM, ANGLE_SCALE_MM, ANGLE_SCALE_MM] * model.P
    scale = np.concatenate([np.where(angle, ANGLE_SCALE_MM, 1.0), [1.0] * 3, per_place])
    preferred = preferred_all[cand]
    order = np.concatenate([np.flatnonzero(preferred), np.flatnonzero(~preferred)])
    priority = np.concatenate([np.arange(k, n_d), order])
    droppable = np.arange(n_d) < k
    Jc: Array = np.asarray(np.linalg.qr(model.design(s0).reshape(-1, n_d), mode="r"), dtype=float)
    ident = analyse(Jc, names, scale, priority, droppable)
    dropped = set(ident.unidentifiable)
    keep = np.array([j for j, n in zip(cand, names[:k], strict=True) if n not in dropped])
    Jn = Jc / scale
    kept = [i for i, n in enumerate(names) if n not in dropped]
    why = {}
    for name in sorted(dropped, key=names.index):
        coef, *_ = np.linalg.lstsq(Jn[:, kept], Jn[:, names.index(name)], rcond=None)
        top = np.argsort(-np.abs(coef))[:3]
        combo = " ".join(f"{coef[t]:+.2f} {names[kept[t]]}" for t in top if abs(coef[t]) > 1e-3)
        why[name] = f"equals {combo}" if combo else "does not move the ball"
    # Weak directions of the unknowns actually solved for (5 per placement).
    keep = keep.astype(np.int64)
    m_k = _Model(session, keep)
    _, J5 = m_k.evaluate(_initial_state(m_k, session, p))
    J5c = np.asarray(np.linalg.qr(J5.reshape(-1, m_k.n_x), mode="r"), dtype=float)
    names5 = _names(N, keep, session.placements)
    ident.weak_directions = analyse(J5c, names5, _scale(N, keep, m_k.P)).weak_directions
    return keep, ident, why


def calibrate_constraints(
    session: ConstraintSession,
    *,
    parameters: str | list[str] = "all",
    ridge_mm: float | None = None,
    robust: Robust = "none",
    huber_k: float = HUBER_K,
    max_iterations: int = 100,
    max_reweightings: int = 30,
) -> ConstraintResult:
    """Identify the MDH errors, the ball's offset and every placement's socket line.

    parameters : ``"all"`` (every error the structure allows), ``"default"`` (the minimal
        default set of :func:`~multical.identify.parameters.default_error_mask`, minus what
        the structure drops) or a list of error names;
    ridge_mm : None, or the ridge of the module doc (mm; angles as arc at 1 m);
    robust : ``"huber"`` for Huber weights by IRLS with threshold ``huber_k`` robust sigmas.
    """
    if robust not in ("none", "huber"):
        raise InputError("robust", f"is {robust!r}; expected 'none' or 'huber'")
    if not (math.isfinite(huber_k) and huber_k > 0):
        raise InputError("huber_k", f"is {huber_k}; expected a positive number")
    if ridge_mm is not None and not (math.isfinite(ridge_mm) and ridge_mm > 0):
        raise InputError("ridge_mm", f"is {ridge_mm}; expected a positive number of mm or None")
    N = session.robot.n_joints
    cand = _candidates(N, parameters)
    keep, ident, why = _structure(session, cand, parameters == "default")
    model = _Model(session, keep)
    scale = _scale(N, keep, model.P)
    s0 = _initial_state(model, session, session.tool_frameN_mm)
    w = np.ones(session.n_readings)
    fit = _lm(model, s0, w, ridge_mm, scale, max_iterations)
    report: RobustReport | None = None
    if robust == "huber":
        rounds, sc, c = 0, float("nan"), float("nan")
        for rounds in range(1, max_reweightings + 1):  # noqa: B007 (reported)
            norm = np.linalg.norm(fit.residual, axis=1)
            sc = float(np.median(norm)) / CHI3_MEDIAN
            c = huber_k * sc
            new = np.where(norm <= c, 1.0, c / np.maximum(norm, 1e-300))
            change = float(np.max(np.abs(new - w)))
            w = new
            fit = _lm(model, fit.state, w, ridge_mm, scale, max_iterations)
            if change < 1e-6:
                break
        report = RobustReport(huber_k, sc, c, w, rounds)
    return _result(session, keep, fit, ident, why, ridge_mm, report)


def _result(
    session: ConstraintSession,
    keep: NDArray[np.int64],
    fit: _Fit,
    ident: Identifiability,
    why: dict[str, str],
    ridge_mm: float | None,
    robust: RobustReport | None,
) -> ConstraintResult:
    N = session.robot.n_joints
    s = fit.state
    names = _names(N, keep, session.placements)
    dof = 3 * session.n_readings - len(names)
    factor = fit.rss / dof if dof > 0 else float("nan")
    try:
        std = np.sqrt(np.maximum(np.linalg.inv(fit.JtJ).diagonal() * factor, 0.0))
    except np.linalg.LinAlgError:
        std = np.full(len(names), np.nan)
    mdh = session.robot.mdh.ravel().copy()
    mdh[keep] += s.e
    all_names = error_names(N)
    warnings = [] if fit.success else [f"solver did not converge: {fit.message}"]
    warnings += [f"weakly identifiable combination: {wd}" for wd in ident.weak_directions]
    return ConstraintResult(
        robot=session.robot.with_mdh(mdh.reshape(N, 5)),
        nominal=session.robot,
        tool_frameN_mm=s.p.copy(),
        placements=session.placements,
        line_origin_base_mm=s.c.copy(),
        line_direction_base=s.u.copy(),
        sockets_x_mm=session.sockets_x_mm,
        names=names,
        std_errors=std,
        errors={all_names[j]: float(v) for j, v in zip(keep, s.e, strict=True)},
        identified=names,
        left_out=why,
        identifiability=ident,
        residual_base_mm=fit.residual,
        ridge_mm=ridge_mm,
        robust=robust,
        success=fit.success,
        message=fit.message,
        iterations=fit.iterations,
        warnings=warnings,
    )
