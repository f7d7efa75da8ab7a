"""Identification from a mixed session: device readings and tracker points of one robot.

The robot's MDH errors ``e`` are shared; each part keeps its own unknowns (docs/models.md
"Mixed sessions"):

- device readings (:mod:`multical.identify.solver`'s residual and Jacobian): the device frame
  ``T_base_W`` (6), the rod's ball the TCP: ``r_d = f(q, e) - T_base_W p_W`` (mm, base frame);
- tracker points and poses (:mod:`multical.identify.tracker`'s ``_Model.evaluate``): the
  target's offset in frame N (3), with poses the probe's orientation (3), and the instrument
  frame ``T_I_base`` (6): ``r_t = T_I_base FK(q, e) p_N - m`` (mm in I; rad for poses).

Unknowns, in order: the identified errors (k), W's turn and translation (6), then the tracker
part's own (9, or 12 with poses). The two residuals are stacked, each whitened by its own
noise so the sum of squares is a chi-square: the device rows by the :class:`NoiseModel`'s
whitening (default: ``sensor_mm`` = 0.003 mm per coordinate), the tracker rows by each point's
``sigma_mm`` (and pose's ``sigma_deg``) when the session gives them, else by
``TRACKER_SIGMA_MM`` (poses: a rad as ``orientation_lever_mm`` mm of that sigma). A part's
weight is therefore its precision: a device reading counts (0.025 / 0.003)^2 ~ 70 times a
default tracker point.

Identifiable set: :func:`analyse` on the stacked design Jacobian at the nominal model, in mm
(unwhitened, as for each part alone; the device's pose columns at the model TCP): the device
frame, the instrument frame and the tool first and never dropped, then the default minimal
errors, then the rest; an error in an unidentifiable combination is held at nominal and
named with it. The target is judged where the session's initial guess puts it (on the last
joint axis when within the tracker's ``MIN_LEVER_MM`` of it, as :func:`calibrate_tracker`
does; the analysis is not repeated at the fitted target). A frame combination the data leave
free is not moved (the minimum-norm step).
The solver is :func:`levenberg_marquardt` with the analytic Jacobian.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from multical.identify.identifiability import Identifiability, analyse
from multical.identify.initial import initial_frame
from multical.identify.levenberg import levenberg_marquardt
from multical.identify.noise import NoiseModel
from multical.identify.parameters import POSE_NAMES, default_error_mask, physical_scale
from multical.identify.solver import _Problem
from multical.identify.tracker import (
    ORIENTATION_LEVER_MM,
    _analysis_target,
    _design,
    _initial_state,
    _left_out,
    _Model,
    _names,
    _retract,
    _scale,
    _State,
    _whitening,
)
from multical.kinematics.transforms import exp_so3, inv_T, make_T
from multical.kinematics.twists import release
from multical.measurement.errors import InputError
from multical.measurement.session import MixedSession
from multical.measurement.tracker import TrackerSession
from multical.robots.model import Robot
from multical.robots.rod import Rod

Array = NDArray[np.float64]

MIXED_RESULT_FORMAT = "multical.mixed-result/1"
TRACKER_SIGMA_MM = 0.025
"""Per-coordinate standard deviation of a tracker point that carries no ``sigma_mm``: a laser
tracker's typical 15 um + 6 um/m at 1.5 m, rounded up."""


@dataclass(frozen=True)
class _MixedState:
    R_W: Array  # (3, 3) R_base_W
    t_W: Array  # (3,) t_base_W, mm
    tracker: _State  # the errors e, the tool and the instrument frame


class _Mixed:
    """Fixed data of one mixed identification: the two parts' models over the errors ``sel``
    (flat indices into the (N, 5) table; the device's TCP table has the same layout)."""

    def __init__(self, session: MixedSession, sel: NDArray[np.int64], noise: NoiseModel) -> None:
        d, t = session.device, session.tracker
        mask = np.zeros(d.tcp_mdh.size, dtype=bool)
        mask[sel] = True
        self.sel, self.k = sel, len(sel)
        self.device = _Problem(d.tcp_mdh, mask, d.joints_rad, d.p_W_mm, d.position_index)
        self.tracker = _Model(t, sel)
        self.n_d = 3 * d.n_readings
        self.n_unknowns = self.k + 6 + self.tracker.n_extra
        _, J0 = self.device.full_jacobian(None)
        self.white_d = noise.whitening(d.position_index, self.device.joint_jacobian(J0))
        self.scale = np.concatenate([physical_scale(mask), _scale(self.tracker)[self.k :]])

    def evaluate(self, s: _MixedState, design: bool = False) -> tuple[Array, Array, Array, Array]:
        """Device residual (3n_d,) mm, tracker residual (n_t, rows), and their Jacobians over
        all unknowns, unwhitened: (3n_d, p) and (n_t, rows, p). ``design``: the device's pose
        columns at the model TCP (the noise-free problem's, for the rank analysis)."""
        k, d = self.k, self.device
        tcp, Jf = d.full_jacobian(s.tracker.e)
        w_base = tcp - s.t_W if design else None
        Jd = d.jacobian(Jf, s.R_W, w_base=w_base, weighted=False)
        rd = d.raw_residual(tcp, s.R_W, s.t_W).ravel()
        rt, Jt = self.tracker.evaluate(s.tracker)
        Jd_all = np.zeros((self.n_d, self.n_unknowns))
        Jd_all[:, : k + 6] = Jd
        Jt_all = np.zeros((*Jt.shape[:2], self.n_unknowns))
        Jt_all[:, :, :k] = Jt[:, :, :k]
        Jt_all[:, :, k + 6 :] = Jt[:, :, k:]
        return rd, rt, Jd_all, Jt_all

    def design(self, s: _MixedState) -> Array:
        """(rows, p) the stacked design Jacobian in mm (:func:`tracker._design`'s rows)."""
        _, _, Jd, Jt = self.evaluate(s, design=True)
        return np.vstack([Jd, _design(self.tracker, Jt)])

    def retract(self, s: _MixedState, dx: Array) -> _MixedState:
        k = self.k
        tr = _retract(s.tracker, np.concatenate([dx[:k], dx[k + 6 :]]), self.tracker)
        return _MixedState(exp_so3(dx[k : k + 3]) @ s.R_W, s.t_W + dx[k + 3 : k + 6], tr)

    def names(self) -> list[str]:
        tracker = _names(self.tracker, None)
        return tracker[: self.k] + list(POSE_NAMES) + tracker[self.k :]

    def close(self) -> None:
        if self.device.small is not None:  # its buffers serve the next solve of this shape
            release(self.device.small)


def _start(model: _Mixed, session: MixedSession) -> _MixedState:
    """Nominal errors; W by a rigid fit of the readings to the nominal TCPs; the tracker
    part's start as :func:`calibrate_tracker`'s."""
    tcp0 = model.device.tcp(np.zeros(model.k))
    T0 = initial_frame(session.device.p_W_mm, tcp0)
    return _MixedState(
        T0[:3, :3].copy(), T0[:3, 3].copy(), _initial_state(model.tracker, session.tracker)
    )


@dataclass
class MixedResult:
    """A calibration from device readings and tracker points of one robot.

    robot : the calibrated robot (flange table); rod : the device part's rod;
    T_base_W : (4, 4) the device frame in MDH frame 0; T_base_I : (4, 4) the instrument frame;
    target_frameN_mm : (3,) identified target in frame N; R_frameN_probe : (3, 3) or None;
    names / std_errors : every unknown (mm, rad; NaN where not identified);
    identified / left_out : as :class:`TrackerResult`;
    residual_W_mm : (n_d, 3) device residual ``f(q, e) - T_base_W p_W``, base frame, mm;
    residual_I_mm : (n_t, 3) tracker position residual in I, mm;
    noise / tracker_sigma_mm : the weights used (tracker: None = the points' own sigma_mm);
    chi_square / dof : the whitened residual sum of squares and its degrees of freedom.
    """

    robot: Robot
    nominal: Robot
    rod: Rod
    T_base_W: Array
    T_base_I: Array
    target_frameN_mm: Array
    R_frameN_probe: Array | None
    names: list[str]
    std_errors: Array
    errors: dict[str, float]
    identified: list[str]
    left_out: dict[str, str]
    identifiability: Identifiability
    residual_W_mm: Array
    residual_I_mm: Array
    noise: NoiseModel
    tracker_sigma_mm: float | None
    chi_square: float
    dof: int
    success: bool
    message: str
    iterations: int
    warnings: list[str] = field(default_factory=list)

    @property
    def rank(self) -> int:
        return len(self.identified)

    def residual_stats(self) -> dict[str, dict[str, float]]:
        """Per part: rms, mean and max of the residual's norm, mm."""

        def stats(r: Array) -> dict[str, float]:
            d = np.linalg.norm(r, axis=1)
            return {
                "rms_mm": float(np.sqrt(np.mean(d**2))),
                "mean_mm": float(d.mean()),
                "max_mm": float(d.max()),
                "n_readings": len(d),
            }

        return {"device": stats(self.residual_W_mm), "tracker": stats(self.residual_I_mm)}

    def to_dict(self) -> dict[str, Any]:
        """The ``multical.mixed-result/1`` document (docs/formats.md)."""
        angle = [
            n.startswith(("dtheta", "dalpha", "dbeta", "W_r", "I_r", "tool_r")) for n in self.names
        ]
        params = [
            {
                "name": n,
                "unit": "deg" if a else "mm",
                "std_error": None if not math.isfinite(s) else (math.degrees(s) if a else s),
                **(
                    {"value": math.degrees(self.errors[n]) if a else self.errors[n]}
                    if n in self.errors
                    else {}
                ),
            }
            for n, a, s in zip(self.names, angle, self.std_errors.tolist(), strict=True)
        ]
        return {
            "format": MIXED_RESULT_FORMAT,
            "robot": {
                "model": self.robot.model,
                "mdh": self.robot.mdh_rows(),
                "joint_limits_deg": np.rad2deg(self.robot.joint_limits_rad).tolist(),
            },
            "nominal": {"mdh": self.nominal.mdh_rows()},
            "rod": {
                "l1_mm": self.rod.l1_mm,
                "l2_mm": self.rod.l2_mm,
                "gamma_deg": self.rod.gamma_deg,
            },
            "T_base_W": self.T_base_W.tolist(),
            "T_base_I": self.T_base_I.tolist(),
            "target_frameN_mm": self.target_frameN_mm.tolist(),
            "tool": None
            if self.R_frameN_probe is None
            else {"R_frameN_probe": self.R_frameN_probe.tolist()},
            "parameters": params,
            "identified": self.identified,
            "left_out": self.left_out,
            "weights": {
                "device_noise": vars(self.noise),
                "tracker_sigma_mm": self.tracker_sigma_mm,
            },
            "residuals": self.residual_stats(),
            "chi_square": self.chi_square,
            "dof": self.dof,
            "success": self.success,
            "message": self.message,
            "iterations": self.iterations,
            "warnings": self.warnings,
        }

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))


def _free_basis(design_n: Array) -> Array | None:
    """Basis of the directions the readings fix in scaled unknowns (None: all)."""
    lam, V = np.linalg.eigh(design_n.T @ design_n)
    sv = np.sqrt(np.maximum(lam, 0.0))
    if sv[0] > 1e-9 * sv[-1]:
        return None
    return np.asarray(V[:, sv > 1e-9 * sv[-1]])


def _structure(
    session: MixedSession, noise: NoiseModel
) -> tuple[NDArray[np.int64], Identifiability, dict[str, str]]:
    """The identified errors among all 5N, the analysis, and why each held error is held."""
    s_a = MixedSession(
        session.device,
        _with_target(session, _analysis_target(np.asarray(session.tracker.target_frameN_mm))),
    )
    cand = np.arange(session.device.tcp_mdh.size)
    model = _Mixed(s_a, cand, noise)
    try:
        D = model.design(_start(model, s_a))
    finally:
        model.close()
    names, k = model.names(), model.k
    preferred = default_error_mask(session.device.tcp_mdh).ravel()
    errors = np.concatenate([np.flatnonzero(preferred), np.flatnonzero(~preferred)])
    priority = np.concatenate([np.arange(k, model.n_unknowns), errors])
    droppable = np.arange(model.n_unknowns) < k
    Dr: Array = np.asarray(np.linalg.qr(D, mode="r"), dtype=float)  # same normal matrix
    ident = analyse(Dr, names, model.scale, priority, droppable)
    dropped = set(ident.unidentifiable)
    keep = np.array([j for j in cand if names[j] not in dropped], dtype=np.int64)
    cols = [i for i, n in enumerate(names) if n not in dropped]
    ident.weak_directions = analyse(
        Dr[:, cols], [names[i] for i in cols], model.scale[cols]
    ).weak_directions
    return keep, ident, _left_out(Dr / model.scale, names, dropped)


def _with_target(session: MixedSession, p: Array) -> TrackerSession:
    return replace(session.tracker, target_frameN_mm=p)


def _tracker_weights(session: MixedSession, lever_mm: float) -> tuple[Array, float | None]:
    """(n_t, rows) the tracker rows' whitening and the default sigma used (None: the
    session's own sigmas)."""
    t = session.tracker
    own = t.sigma_I_mm is not None and (not t.has_poses or t.sigma_rot_rad is not None)
    if own:
        return _whitening(t, True, lever_mm), None
    return _whitening(t, False, lever_mm) / TRACKER_SIGMA_MM, TRACKER_SIGMA_MM


def calibrate_mixed(
    session: MixedSession,
    *,
    noise: NoiseModel | None = None,
    orientation_lever_mm: float = ORIENTATION_LEVER_MM,
    max_iterations: int = 100,
) -> MixedResult:
    """Identify the MDH errors, the device frame, the instrument frame and the tool from a
    mixed session (module doc). ``noise``: the device readings' (default ``NoiseModel()``);
    ``orientation_lever_mm``: for poses without ``sigma_deg``, a rad weighs as this many mm."""
    if not (math.isfinite(orientation_lever_mm) and orientation_lever_mm > 0):
        raise InputError(
            "orientation_lever_mm", f"is {orientation_lever_mm}; expected a length > 0 in mm"
        )
    noise = NoiseModel() if noise is None else noise
    keep, ident, left_out = _structure(session, noise)
    white_t, tracker_sigma = _tracker_weights(session, orientation_lever_mm)
    model = _Mixed(session, keep, noise)
    try:
        return _solve(
            session, model, ident, left_out, white_t, tracker_sigma, noise, max_iterations
        )
    finally:
        model.close()


def _solve(
    session: MixedSession,
    model: _Mixed,
    ident: Identifiability,
    left_out: dict[str, str],
    white_t: Array,
    tracker_sigma: float | None,
    noise: NoiseModel,
    max_iterations: int,
) -> MixedResult:
    s0 = _start(model, session)
    P = _free_basis(model.design(s0) / model.scale)
    p = model.n_unknowns

    def whitened(s: _MixedState) -> tuple[tuple[Array, Array], Array, Array]:
        rd, rt, Jd, Jt = model.evaluate(s)
        r = np.concatenate([model.white_d @ rd, (rt * white_t).ravel()])
        J = np.vstack([model.white_d @ Jd, (Jt * white_t[:, :, None]).reshape(-1, p)])
        J = J / model.scale
        return (rd.reshape(-1, 3), rt), r, J if P is None else J @ P

    def step(s: _MixedState, z: Array) -> tuple[_MixedState, float]:
        scaled = z if P is None else P @ z
        return model.retract(s, scaled / model.scale), float(np.max(np.abs(scaled)))

    out = levenberg_marquardt(whitened, step, s0, max_iterations)
    s, (rd, rt) = out.state, out.extra
    # covariance in the fixed directions (absolute: the weights are the noise's sigmas)
    J = out.jacobian
    live = np.abs(J).sum(axis=1) > 0  # a point's orientation rows are no equations
    Jl = J[live]
    cov_z = np.linalg.pinv(Jl.T @ Jl)
    Pm = np.eye(p) if P is None else P
    cov = Pm @ cov_z @ Pm.T / np.outer(model.scale, model.scale)
    std = np.sqrt(np.maximum(cov.diagonal(), 0.0))
    names = model.names()
    std[[i for i, n in enumerate(names) if n in set(ident.unfixed)]] = np.nan
    dof = int(live.sum()) - Jl.shape[1]
    chi2 = float(out.residual @ out.residual)
    N = session.device.robot.n_joints
    mdh = session.device.robot.mdh.ravel().copy()
    mdh[model.sel] += s.tracker.e
    robot = session.device.robot.with_mdh(mdh.reshape(N, 5))
    warnings = [] if out.success else [f"solver did not converge: {out.message}"]
    if not ident.full_rank and ident.unfixed:
        warnings.append(
            f"not fixed by these readings (left at the start): {', '.join(ident.unfixed)}"
        )
    warnings += [
        f"weakly identifiable combination (noise amplified): {w}" for w in ident.weak_directions
    ]
    if dof <= 0:
        warnings.append("no spare equations: the residual cannot estimate the noise")
    tr = s.tracker
    return MixedResult(
        robot=robot,
        nominal=session.device.robot,
        rod=session.device.rod,
        T_base_W=make_T(s.R_W, s.t_W),
        T_base_I=inv_T(make_T(tr.R, tr.t)),
        target_frameN_mm=tr.p.copy(),
        R_frameN_probe=tr.Rt.copy() if model.tracker.pose else None,
        names=names,
        std_errors=std,
        errors={names[i]: float(v) for i, v in enumerate(tr.e)},
        identified=[n for n in names if n not in set(ident.unfixed)],
        left_out=left_out,
        identifiability=ident,
        residual_W_mm=rd.copy(),
        residual_I_mm=rt[:, :3].copy(),
        noise=noise,
        tracker_sigma_mm=tracker_sigma,
        chi_square=chi2,
        dof=dof,
        success=out.success,
        message=out.message,
        iterations=out.iterations,
        warnings=warnings,
    )
