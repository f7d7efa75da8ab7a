"""Identification from tracker points and poses: the MDH errors, the instrument frame, the
tool and, optionally, joint compliance.

Model, per reading i (docs/models.md "Tracker points", docs/formats.md)::

    r_i   = T_I_base (FK(q_i + dq_i, e) p_N) - m_i                  (mm, in I)
    rho_i = vee(skew(R_I_base R_0N(q_i + dq_i, e) R_N_probe R_i^T))  (rad, in I; poses)

``FK(q, e)`` is MDH frame N of the nominal table plus the errors e, ``p_N`` the target's
offset in frame N (a general 3-D offset: three unknowns), ``R_N_probe`` the probe's
orientation on the flange (three unknowns, poses only; with ``p_N`` the tool frame),
``T_I_base`` the robot base in the instrument's frame (six unknowns; its inverse ``T_base_I``
is reported), ``m_i`` and ``R_i`` the measured position and orientation, and ``dq_i`` the
joint-angle terms of :class:`TrackerCompliance` (zero for the geometric model): the compliant
joints' gravity deflection and the periodic joint errors (harmonics of each joint's own angle;
under a prior, each coefficient's ``c / sigma`` is a further row of the least squares, weighed
against ``HARMONIC_PRIOR_RESIDUAL_MM``, and the coefficients are left out of the structure's
rank analysis: the prior fixes them). The position residual lives in the instrument's frame so
that a per-reading, per-coordinate standard deviation of the instrument weighs it exactly:
``r_i / sigma_i``. The orientation residual is sin(angle) times the axis of the turn from
measured to predicted; weighted, it is divided by the pose's sigma (rad); unweighted, it is
multiplied by ``orientation_lever_mm`` so that it counts as the mm the same turn makes at that
distance. Its Jacobian is exact: a left turn ``delta`` of the prediction changes it by ``(tr(A)
I - A) delta / 2`` with ``A`` the rotation inside ``vee(skew(.))``.

Identifiable set: from the structure, as for device readings (:func:`analyse` on the design
Jacobian at the nominal model, here over all 5N errors): the frame and the target come first
and are never dropped, then the default minimal errors, then the rest; an error inside an
unidentifiable combination is held at nominal and reported with the combination. With the
target free, link N's five parameters are all taken up by it (everything after joint N's turn
is one rigid offset; with poses, the tool frame takes them), and theta_1 / d_1 by the frame.
Compliance coefficients come last in the priority: one the data cannot tell from the
geometry is dropped (its joint held rigid). The analysis is made at the session's
initial target and again at the fitted one; a target within ``MIN_LEVER_MM`` of the last joint
axis is judged on it (the axis's direction then does not move the point: two errors fewer;
a pose's orientation shows it again).

Robust option: Huber weights on each reading's whitened residual norm by iteratively
reweighted least squares: ``w_i = min(1, c / |r_i|)`` with ``c = huber_k * s``, where ``s`` is
the residuals' robust scale: the median of ``|r_i| / m_i``, ``m_i`` the median norm of a
standard normal vector of the reading's dimension (1.538 for a point's 3, 2.313 for a pose's
6), re-estimated at each reweighting. The result reports c, s and the readings that were
down-weighted.

The solver is Levenberg-Marquardt with the analytic Jacobian (the frame updated on the
manifold, ``R <- Exp(omega) R``), in the identified subspace.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from multical.identify.compliance import (
    HARMONIC_PRIOR_RESIDUAL_MM,
    TrackerCompliance,
    tracker_compliance_from_dict,
)
from multical.identify.identifiability import Identifiability, analyse
from multical.identify.levenberg import levenberg_marquardt
from multical.identify.parameters import ANGLE_SCALE_MM, default_error_mask, error_names
from multical.kinematics.mdh import ALPHA, BETA, THETA, chain, jacobian_from_chain
from multical.kinematics.transforms import exp_so3, inv_T, kabsch, make_T, nearest_rotation
from multical.measurement.errors import InputError
from multical.measurement.tracker import TrackerSession, xyz_deg_from_R
from multical.robots.model import Robot

Array = NDArray[np.float64]

TARGET_NAMES = ("target_x", "target_y", "target_z")
"""The target's offset in MDH frame N, mm."""
TOOL_NAMES = ("tool_rx", "tool_ry", "tool_rz")
"""The probe's orientation in frame N: a small rotation (rad) applied on the left of
``R_N_probe`` (poses only)."""
FRAME_NAMES = ("I_rx", "I_ry", "I_rz", "I_tx", "I_ty", "I_tz")
"""The robot base in the instrument frame: a small rotation (rad) applied on the left of
``R_I_base`` and a translation (mm) added to ``t_I_base``."""
TRACKER_RESULT_FORMAT = "multical.tracker-result/1"
HUBER_K = 2.5
"""Default Huber threshold in robust standard deviations of a point's 3-D residual norm."""
CHI3_MEDIAN = 1.5382
"""Median of the norm of a 3-D standard normal vector (chi with 3 degrees of freedom)."""
CHI6_MEDIAN = 2.3126
"""Median of the norm of a 6-D standard normal vector (a pose's whitened residual)."""
ORIENTATION_LEVER_MM = 100.0
"""Unweighted, a rad of orientation residual weighs as this many mm of position residual: the
error a turn of the probe by that angle makes at 100 mm from its origin (the size of a 6-DoF
probe and its mount). Weighted, each row is divided by its own sigma instead."""
Robust = Literal["none", "huber"]
MIN_LEVER_MM = 1.0
"""A target closer than this to the last joint axis is judged on it: its turn about the axis
(the angle of the target about it) is then not identified, as for the device readings'
MIN_LEVER_MM."""


def tracker_predictor(doc: Any, where: str = "result") -> Callable[[Array], Array]:
    """From a ``multical.tracker-result/1`` document, the function joints (n, N) rad ->
    the target in the instrument frame (n, 3) mm. Raises InputError naming a bad field."""
    if not isinstance(doc, dict) or doc.get("format") != TRACKER_RESULT_FORMAT:
        raise InputError(f"{where}.format", f"expected {TRACKER_RESULT_FORMAT!r}")
    try:
        from multical.kinematics.mdh import mdh_from_rows

        mdh = mdh_from_rows(doc["robot"]["mdh"])
        target = np.array(doc["target_frameN_mm"], dtype=float).reshape(3)
        T_base_I = np.array(doc["T_base_I"], dtype=float).reshape(4, 4)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(where, f"is not a readable tracker result ({exc})") from None
    if not (np.all(np.isfinite(mdh)) and np.all(np.isfinite(target))):
        raise InputError(where, "holds a non-finite number")
    compliance, c = None, np.zeros(0)
    if doc.get("compliance") is not None:
        compliance, c = tracker_compliance_from_dict(doc["compliance"], where)

    def predict(q_rad: Array) -> Array:
        return _predict(mdh, target, T_base_I, q_rad, compliance, c)

    return predict


def target_in_base_mm(mdh: Array, target_frameN_mm: Array, q_rad: Array) -> Array:
    """(n, 3) a target at ``target_frameN_mm`` in MDH frame N, in the base (frame 0), mm, for
    the table ``mdh`` (N, 5) at joints q_rad (n, N)."""
    q = np.atleast_2d(np.asarray(q_rad, dtype=float))
    p = np.asarray(target_frameN_mm, dtype=float)
    tool = [math.atan2(p[1], p[0]), p[2], math.hypot(p[0], p[1]), 0.0, 0.0]
    aug = np.vstack([np.asarray(mdh, dtype=float), tool])
    return chain(aug, np.hstack([q, np.zeros((len(q), 1))])).tcp_base


@dataclass(frozen=True)
class _State:
    e: Array  # (k,) selected MDH errors
    c: Array  # (m,) compliance coefficients (rad per N m, or per N m of one mass group)
    p: Array  # (3,) target in frame N, mm
    Rt: Array  # (3, 3) R_N_probe (the probe's orientation in frame N; unused for points)
    R: Array  # (3, 3) R_I_base
    t: Array  # (3,) t_I_base, mm


def _vee_skew(A: Array) -> Array:
    """(n, 3) the axial vector of the skew part of A (n, 3, 3): ``sin(angle) * axis``."""
    return 0.5 * np.stack(
        [A[:, 2, 1] - A[:, 1, 2], A[:, 0, 2] - A[:, 2, 0], A[:, 1, 0] - A[:, 0, 1]], axis=1
    )


class _Model:
    """Fixed data of one identification: residual and Jacobian of a state.

    Unknowns, in order: the selected MDH errors (k), the compliance coefficients (m), the
    target (3), with poses the probe's orientation in frame N (3, a turn applied on the
    left of ``R_N_probe``), the frame's turn (3) and translation (3). Rows per reading: the
    position (3, mm in I) and, with poses, the orientation (3, rad in I; zero weight for a
    reading that is a point).
    """

    def __init__(
        self,
        session: TrackerSession,
        sel: NDArray[np.int64],
        compliance: TrackerCompliance | None = None,
    ) -> None:
        self.mdh0 = np.asarray(session.robot.mdh, dtype=float)
        self.N = self.mdh0.shape[0]
        self.sel = sel
        self.k = len(sel)
        self.q = np.hstack([session.joints_rad, np.zeros((session.n_readings, 1))])
        self.m = session.points_I_mm
        self.n = session.n_readings
        self.pose = session.has_poses
        self.rows = 6 if self.pose else 3
        mask = session.pose_mask
        self.pose_mask = mask
        R_meas = np.broadcast_to(np.eye(3), (self.n, 3, 3)).copy()
        if session.R_I_probe is not None:
            R_meas[mask] = session.R_I_probe[mask]
        self.R_meas = R_meas
        if compliance is not None and compliance.n_params:
            self.tau, self.c_joint = compliance.columns(self.mdh0, session.joints_rad)
        else:
            self.tau, self.c_joint = np.zeros((self.n, 0)), np.zeros(0, dtype=np.int64)
        self.mc = self.tau.shape[1]
        prior = (
            compliance.prior_mask
            if compliance is not None and compliance.n_params
            else np.zeros(0, dtype=bool)
        )
        self.prior_idx = self.k + np.flatnonzero(prior)
        """Unknowns under the harmonic prior (indices into the unknown vector)."""
        self.prior_rad = (
            compliance.harmonic_prior_rad
            if compliance is not None and compliance.harmonic_prior_rad is not None
            else float("nan")
        )
        self.n_extra = 12 if self.pose else 9
        self.n_unknowns = self.k + self.mc + self.n_extra

    def kinematics(self, e: Array, c: Array, p: Array) -> tuple[Array, Array, Array, Any]:
        """Target in the base frame (n, 3), its Jacobian (n, 3, k + m) over the errors and the
        compliances, the rotation of frame N (n, 3, 3) and the chain. The target is appended
        as a fixed link (theta, d, a) whose origin is p, so the chain's TCP Jacobian is the
        target's. The compliant joints sit at ``q + tau c``."""
        mdh = self.mdh0.ravel().copy()
        mdh[self.sel] += e
        tool = [math.atan2(p[1], p[0]), p[2], math.hypot(p[0], p[1]), 0.0, 0.0]
        aug = np.vstack([mdh.reshape(self.N, 5), tool])
        q = self.q
        if self.mc:
            q = q.copy()
            np.add.at(q.T, self.c_joint, (self.tau * c).T)
        ch = chain(aug, q)
        f = ch.tcp_base
        Jall = jacobian_from_chain(ch)  # (5(N+1), 3, n)
        Je = np.transpose(Jall[self.sel], (2, 1, 0))  # (n, 3, k)
        if self.mc:
            Jc = np.transpose(Jall[5 * self.c_joint + THETA], (2, 1, 0)) * self.tau[:, None, :]
            Je = np.concatenate([Je, Jc], axis=2)
        RN = np.transpose(ch.frames[self.N, :, :, :3], (1, 0, 2))  # (n, 3 comp, 3 axes)
        return f, Je, RN, ch

    def _angular(self, ch: Any) -> Array:
        """(n, 3, k + m) the turn of frame N per unit of each error and compliance, base frame
        (theta: the joint axis z_{i-1}; alpha: the intermediate x axis; beta: y_i; d, a:
        none)."""
        fr = ch.frames
        N = self.N
        W4 = np.zeros((N, 5, 3, self.n))
        W4[:, THETA] = fr[:N, :, :, 2]
        W4[:, ALPHA] = ch.x_mid[:N]
        W4[:, BETA] = fr[1 : N + 1, :, :, 1]
        W = W4.reshape(5 * N, 3, self.n)
        out = np.transpose(W[self.sel], (2, 1, 0))
        if self.mc:
            Wc = np.transpose(W[5 * self.c_joint + THETA], (2, 1, 0)) * self.tau[:, None, :]
            out = np.concatenate([out, Wc], axis=2)
        return np.asarray(out)

    def evaluate(self, s: _State) -> tuple[Array, Array]:
        """Residual (n, rows) in I and the Jacobian (n, rows, n_unknowns)."""
        f, Je, RN, ch = self.kinematics(s.e, s.c, s.p)
        w = f @ s.R.T  # R f, (n, 3)
        r = w + s.t - self.m
        ke = self.k + self.mc
        J = np.zeros((self.n, self.rows, self.n_unknowns))
        J[:, :3, :ke] = np.einsum("ab,nbk->nak", s.R, Je)
        J[:, :3, ke : ke + 3] = np.einsum("ab,nbc->nac", s.R, RN)
        o = ke + 6 if self.pose else ke + 3  # the frame's turn
        # d (Exp(omega) w) / d omega = -[w]_x
        J[:, 0, o + 1], J[:, 0, o + 2] = w[:, 2], -w[:, 1]
        J[:, 1, o], J[:, 1, o + 2] = -w[:, 2], w[:, 0]
        J[:, 2, o], J[:, 2, o + 1] = w[:, 1], -w[:, 0]
        J[:, :3, o + 3 :] = np.eye(3)
        if not self.pose:
            return r, J
        # Orientation: A = R_pred R_meas^T with R_pred = R_I_base R_0N R_N_probe; the residual
        # is vee(skew(A)) (sin(angle) axis, rad) and a left turn delta of R_pred in I changes it
        # by G delta, G = (tr(A) I - A) / 2 (exact).
        R_I_N = np.einsum("ab,nbc->nac", s.R, RN)
        A = np.einsum("nab,bc,ndc->nad", R_I_N, s.Rt, self.R_meas)
        rho = _vee_skew(A)
        G = 0.5 * (np.trace(A, axis1=1, axis2=2)[:, None, None] * np.eye(3) - A)
        GR = np.einsum("nab,bc->nac", G, s.R)
        J[:, 3:, :ke] = np.einsum("nab,nbk->nak", GR, self._angular(ch))
        J[:, 3:, ke + 3 : ke + 6] = np.einsum("nab,nbc->nac", G, R_I_N)
        J[:, 3:, o : o + 3] = G
        return np.hstack([r, rho]), J


def _retract(s: _State, dx: Array, model: _Model) -> _State:
    k, ke = model.k, model.k + model.mc
    Rt = s.Rt
    o = ke + 3
    if model.pose:
        Rt = exp_so3(dx[o : o + 3]) @ s.Rt
        o += 3
    return _State(
        s.e + dx[:k],
        s.c + dx[k:ke],
        s.p + dx[ke : ke + 3],
        Rt,
        exp_so3(dx[o : o + 3]) @ s.R,
        s.t + dx[o + 3 :],
    )


@dataclass
class _Fit:
    state: _State
    residual: Array  # (n, rows) unweighted: mm in I, then rad with poses
    J: Array  # (rows n, n_unknowns) whitened and weighted, at the solution
    rw: Array  # (rows n,) whitened and weighted residual
    iterations: int
    success: bool
    message: str


def _lm(
    model: _Model,
    s: _State,
    white: Array,
    P: Array | None,
    scale: Array,
    max_iterations: int,
    prior_w: float = 0.0,
) -> _Fit:
    """Levenberg-Marquardt on ``sum |white_i * r_i|^2`` (white (n, rows): weight / sigma),
    plus ``sum (prior_w c_h)^2`` over the coefficients under the harmonic prior."""
    rows = model.rows * model.n
    n_prior = len(model.prior_idx)
    J_prior = np.zeros((n_prior, model.n_unknowns))
    J_prior[np.arange(n_prior), model.prior_idx] = prior_w

    def weighted(s: _State) -> tuple[Array, Array, Array]:
        r, J = model.evaluate(s)
        Jw = (J * white[:, :, None]).reshape(rows, model.n_unknowns)
        rw = (r * white).ravel()
        if n_prior:
            # the prior's rows: each coefficient over its sigma, in the readings' whitened units
            rw = np.concatenate([rw, prior_w * s.c[model.prior_idx - model.k]])
            Jw = np.vstack([Jw, J_prior])
        Jw = Jw / scale
        return r, rw, Jw if P is None else Jw @ P

    def step(s: _State, z: Array) -> tuple[_State, float]:
        scaled = z if P is None else P @ z
        return _retract(s, scaled / scale, model), float(np.max(np.abs(scaled)))

    out = levenberg_marquardt(weighted, step, s, max_iterations)
    s, r, rw = out.state, out.extra, out.residual
    _, Jfull = model.evaluate(s)
    Jw = (Jfull * white[:, :, None]).reshape(rows, model.n_unknowns)
    if n_prior:
        Jw = np.vstack([Jw, J_prior])
    return _Fit(s, r, Jw, rw, out.iterations, out.success, out.message)


@dataclass
class RobustReport:
    """What the Huber option did: threshold and scale (in sigmas of the whitened residual, or
    mm when the points carry no sigma), and the points it down-weighted."""

    k: float
    scale: float
    threshold: float
    weights: Array
    reweightings: int

    def to_dict(self) -> dict[str, Any]:
        down = np.flatnonzero(self.weights < 1.0)
        worst = down[np.argsort(self.weights[down])][:20]
        return {
            "loss": "huber",
            "k": self.k,
            "scale": self.scale,
            "threshold": self.threshold,
            "reweightings": self.reweightings,
            "n_downweighted": int(down.size),
            "min_weight": float(self.weights.min()) if self.weights.size else 1.0,
            "most_downweighted": [
                {"reading": int(i), "weight": float(self.weights[i])} for i in worst
            ],
        }


@dataclass
class TrackerResult:
    """A calibration from tracker points and poses.

    robot : the calibrated robot (flange table with the identified errors);
    T_base_I : (4, 4) the instrument frame in MDH frame 0, mm (compose with the robot's
        ``T_base_frame0`` for its own base);
    target_frameN_mm : (3,) identified target in MDH frame N;
    R_frameN_probe : (3, 3) identified probe orientation in frame N (None without poses);
    compliance / compliance_c : the compliance model and its coefficients (None / empty:
        the geometric model);
    names / std_errors : every unknown (errors in mm / rad, compliances rad per N m, target
        mm, tool and frame turns rad, frame translation mm), NaN standard errors for what is
        not identified;
    identified : the names identified; left_out : {error: why} for the errors held at nominal;
    residual_I_mm : (n, 3) unweighted position residual in the instrument frame;
    residual_rot_rad : (n, 3) orientation residual (sin(angle) axis in I; NaN rows for the
        readings that are points), or None without poses.
    """

    robot: Robot
    nominal: Robot
    T_base_I: Array
    target_frameN_mm: Array
    target_initial_frameN_mm: Array
    names: list[str]
    std_errors: Array
    errors: dict[str, float]
    identified: list[str]
    left_out: dict[str, str]
    identifiability: Identifiability
    residual_I_mm: Array
    weighted: bool
    robust: RobustReport | None
    variance_factor: float
    success: bool
    message: str
    iterations: int
    warnings: list[str] = field(default_factory=list)
    R_frameN_probe: Array | None = None
    residual_rot_rad: Array | None = None
    compliance: TrackerCompliance | None = None
    compliance_c: Array = field(default_factory=lambda: np.zeros(0))
    orientation_lever_mm: float = float("nan")

    @property
    def rank(self) -> int:
        return len(self.identified)

    def predict_I_mm(self, q_rad: Array) -> Array:
        """(n, 3) the target in the instrument frame for joints q_rad (n, N), mm."""
        return _predict(self.robot.mdh, self.target_frameN_mm, self.T_base_I, q_rad,
                        self.compliance, self.compliance_c)  # fmt: skip

    def residual_stats(self) -> dict[str, float]:
        d = np.linalg.norm(self.residual_I_mm, axis=1)
        out = {
            "rms_mm": float(np.sqrt(np.mean(d**2))),
            "mean_mm": float(d.mean()),
            "max_mm": float(d.max()),
            "n_readings": len(d),
        }
        if self.residual_rot_rad is not None:
            a = np.linalg.norm(self.residual_rot_rad, axis=1)
            a = a[np.isfinite(a)] * 1000.0
            out.update(rms_orientation_mrad=float(np.sqrt(np.mean(a**2))),
                       max_orientation_mrad=float(a.max()), n_poses=len(a))  # fmt: skip
        return out

    def to_dict(self) -> dict[str, Any]:
        std = {
            n: (None if not np.isfinite(v) else float(v))
            for n, v in zip(self.names, self.std_errors, strict=True)
        }
        tool: dict[str, Any] = {"target_frameN_mm": self.target_frameN_mm.tolist()}
        if self.R_frameN_probe is not None:
            tool["orientation_frameN_xyz_deg"] = xyz_deg_from_R(self.R_frameN_probe).tolist()
            tool["R_frameN_probe"] = self.R_frameN_probe.tolist()
        comp = None
        if self.compliance is not None:
            c_std = np.array([np.nan if std[n] is None else std[n] for n in self.compliance.names])
            comp = self.compliance.to_dict(self.compliance_c, c_std)
        return {
            "format": TRACKER_RESULT_FORMAT,
            "robot": {
                "model": self.robot.model,
                "mdh": self.robot.mdh_rows(),
                "joint_limits_deg": np.rad2deg(self.robot.joint_limits_rad).tolist(),
            },
            "nominal": {"mdh": self.nominal.mdh_rows()},
            "T_base_I": self.T_base_I.tolist(),
            "target_frameN_mm": self.target_frameN_mm.tolist(),
            "target_initial_frameN_mm": self.target_initial_frameN_mm.tolist(),
            "tool": tool,
            "compliance": comp,
            "errors": [_error_entry(n, v, std[n]) for n, v in self.errors.items()],
            "target_std_errors_mm": {n: std[n] for n in TARGET_NAMES},
            "identified": self.identified,
            "left_out": self.left_out,
            "rank": self.rank,
            "n_unknowns": len(self.names),
            "residuals": self.residual_stats(),
            "weighting": {
                "sigma": self.weighted,
                "orientation_lever_mm": None
                if not math.isfinite(self.orientation_lever_mm)
                else self.orientation_lever_mm,
                "variance_factor": self.variance_factor
                if math.isfinite(self.variance_factor)
                else None,
                "robust": None if self.robust is None else self.robust.to_dict(),
            },
            "solver": {
                "success": self.success,
                "message": self.message,
                "iterations": self.iterations,
            },
            "warnings": self.warnings,
        }

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))


def _predict(
    mdh: Array,
    target: Array,
    T_base_I: Array,
    q_rad: Array,
    compliance: TrackerCompliance | None,
    c: Array,
) -> Array:
    """(n, 3) the target in the instrument frame, mm (the compliant joints deflected)."""
    q = np.atleast_2d(np.asarray(q_rad, dtype=float))
    if compliance is not None and compliance.n_params:
        q = q + compliance.deflection_rad(mdh, q, c)
    f = target_in_base_mm(mdh, target, q)
    T = inv_T(T_base_I)
    return np.asarray(f @ T[:3, :3].T + T[:3, 3], dtype=float)


def _error_entry(name: str, value: float, std: float | None) -> dict[str, Any]:
    """One identified error as the result file gives it: angles in degrees."""
    if name.startswith(("dtheta", "dalpha", "dbeta")):
        return {
            "name": name,
            "unit": "deg",
            "value": math.degrees(value),
            "std_error": None if std is None else math.degrees(std),
        }
    return {"name": name, "unit": "mm", "value": value, "std_error": std}


def _names(model: _Model, compliance: TrackerCompliance | None) -> list[str]:
    all_names = error_names(model.N)
    extra = list(TARGET_NAMES) + (list(TOOL_NAMES) if model.pose else []) + list(FRAME_NAMES)
    comp = compliance.names if compliance is not None and model.mc else []
    return [all_names[j] for j in model.sel] + comp + extra


def _scale(model: _Model) -> Array:
    """(n_unknowns,) TCP mm per unit of each unknown at its typical size."""
    angle = np.tile([True, False, False, True, True], model.N)[model.sel]
    tau_rms = np.sqrt(np.mean(model.tau**2, axis=0)) if model.n else np.zeros(model.mc)
    return np.concatenate(
        [
            np.where(angle, ANGLE_SCALE_MM, 1.0),
            ANGLE_SCALE_MM * np.maximum(tau_rms, 1e-6),
            [1.0] * 3,
            [ANGLE_SCALE_MM] * (3 if model.pose else 0),
            [ANGLE_SCALE_MM] * 3,
            [1.0] * 3,
        ]
    )


def _candidates(session: TrackerSession, parameters: str | list[str]) -> NDArray[np.int64]:
    N = session.robot.n_joints
    if parameters in ("default", "all"):
        return np.arange(5 * N)
    if isinstance(parameters, str):
        raise InputError("parameters", f"is {parameters!r}; expected 'default' or a list of names")
    all_names = error_names(N)
    out = []
    for name in parameters:
        if name not in all_names:
            raise InputError("parameters", f"unknown error {name!r}; names look like 'dtheta2'")
        out.append(all_names.index(name))
    return np.array(sorted(set(out)), dtype=np.int64)


def _whitening(session: TrackerSession, weighted: bool, lever_mm: float) -> Array:
    """(n, rows) the weight of each residual row: 1 / sigma when ``weighted`` (position mm,
    orientation rad), else 1 per mm and ``lever_mm`` per rad; 0 for a point's orientation."""
    n = session.n_readings
    if weighted and session.sigma_I_mm is None:
        raise InputError(
            "weighted",
            "the session's points carry no sigma_mm; give the instrument's standard deviations "
            "or calibrate unweighted",
        )
    pos = (
        1.0 / session.sigma_I_mm if weighted and session.sigma_I_mm is not None else np.ones((n, 3))
    )
    if not session.has_poses:
        return np.asarray(pos)
    mask = session.pose_mask
    if weighted:
        if session.sigma_rot_rad is None:
            raise InputError(
                "weighted",
                "the session's poses carry no sigma_deg; give the probe's orientation standard "
                "deviations or calibrate unweighted (orientation_lever_mm weighs them then)",
            )
        rot = np.where(mask, 1.0 / np.where(mask, session.sigma_rot_rad, 1.0), 0.0)
    else:
        rot = np.where(mask, lever_mm, 0.0)
    return np.hstack([pos, np.repeat(rot[:, None], 3, axis=1)])


def _prior_weight(model: _Model, white: Array) -> float:
    """The harmonic prior's row weight in the readings' whitened units: a coefficient of one
    prior sigma weighs as a position coordinate HARMONIC_PRIOR_RESIDUAL_MM off (at the
    readings' median position weight)."""
    if not len(model.prior_idx):
        return 0.0
    return float(np.median(white[:, :3])) * HARMONIC_PRIOR_RESIDUAL_MM / model.prior_rad


def _initial_state(model: _Model, session: TrackerSession) -> _State:
    """The nominal errors, rigid joints, the session's target, the frame by a best rigid fit of
    the nominal positions, and (poses) the probe's orientation as the rotation nearest the
    mean of the measured ones carried into frame N by that frame and the nominal model."""
    p0 = np.asarray(session.target_frameN_mm, dtype=float)
    c0 = np.zeros(model.mc)
    f0, _, RN, _ = model.kinematics(np.zeros(model.k), c0, p0)
    T = kabsch(f0, session.points_I_mm)
    Rt = session.tool_R_frameN_probe.copy()
    if model.pose:
        mask = session.pose_mask
        R_N_meas = np.einsum("nba,cb,ncd->nad", RN[mask], T[:3, :3], model.R_meas[mask])
        Rt = nearest_rotation(R_N_meas.sum(axis=0))
    return _State(np.zeros(model.k), c0, p0.copy(), Rt, T[:3, :3].copy(), T[:3, 3].copy())


def calibrate_tracker(
    session: TrackerSession,
    *,
    parameters: str | list[str] = "default",
    weighted: bool = False,
    robust: Robust = "none",
    huber_k: float = HUBER_K,
    orientation_lever_mm: float = ORIENTATION_LEVER_MM,
    compliance: TrackerCompliance | None = None,
    max_iterations: int = 100,
    max_reweightings: int = 50,
) -> TrackerResult:
    """Identify the MDH errors, the instrument frame and the tool from tracker points and
    poses (module doc).

    parameters : ``"default"`` (every error the structure allows, found from the design
        Jacobian) or a list of error names to consider (still dropped if dependent);
    weighted : weigh each coordinate by 1 / sigma (the session's per-reading sigma_mm, and
        sigma_deg for the orientations);
    robust : ``"huber"`` for Huber weights by IRLS (module doc), with threshold ``huber_k``
        robust standard deviations;
    orientation_lever_mm : unweighted, a rad of orientation residual counts as this many mm;
    compliance : joint compliance identified with the geometry (None: geometric model).
    """
    if robust not in ("none", "huber"):
        raise InputError("robust", f"is {robust!r}; expected 'none' or 'huber'")
    if not (math.isfinite(huber_k) and huber_k > 0):
        raise InputError("huber_k", f"is {huber_k}; expected a positive number")
    if not (math.isfinite(orientation_lever_mm) and orientation_lever_mm > 0):
        raise InputError(
            "orientation_lever_mm", f"is {orientation_lever_mm}; expected a length > 0 in mm"
        )
    cand = _candidates(session, parameters)
    white0 = _whitening(session, weighted, orientation_lever_mm)

    # The identifiable set from the structure (the design Jacobian at the nominal model and
    # the target's current estimate), the fit, and again if the fitted target changes the set.
    keep, comp, ident, why = _structure(session, cand, compliance)
    fit = _fit_set(session, keep, comp, None, white0, max_iterations)
    for _ in range(2):
        keep2, comp2, ident2, why2 = _structure(session, cand, compliance, fit.state.p)
        if np.array_equal(keep2, keep) and comp2 == comp:
            break
        keep, comp, ident, why = keep2, comp2, ident2, why2
        fit = _fit_set(session, keep, comp, fit, white0, max_iterations)
    model = _Model(session, keep, comp)
    names = _names(model, comp)
    scale = _scale(model)
    P = _free_basis(model, fit.state, scale)
    pw = _prior_weight(model, white0)
    report: RobustReport | None = None
    if robust == "huber":
        # the robust scale from each reading's whitened residual norm in units of the median
        # norm of a standard normal vector of its dimension (3 for a point, 6 for a pose)
        dims = np.where(session.pose_mask, CHI6_MEDIAN, CHI3_MEDIAN) if model.pose else CHI3_MEDIAN
        weights = np.ones(session.n_readings)
        rounds, sc, c = 0, float("nan"), float("nan")
        for rounds in range(1, max_reweightings + 1):  # noqa: B007 (reported)
            norm = np.linalg.norm(fit.residual * white0, axis=1)
            sc = float(np.median(norm / dims))
            c = huber_k * sc
            new = np.where(norm <= c, 1.0, c / np.maximum(norm, 1e-300))
            change = float(np.max(np.abs(new - weights)))
            weights = new
            fit = _lm(
                model, fit.state, white0 * np.sqrt(weights)[:, None], P, scale, max_iterations, pw
            )
            if change < 1e-6:
                break
        report = RobustReport(huber_k, sc, c, weights, rounds)
    lever = orientation_lever_mm if model.pose and not weighted else float("nan")
    return _result(session, model, comp, names, fit, ident, why(), weighted, report, lever)


def _analysis_target(p: Array) -> Array:
    """Where the structure is judged: at the target, or on the last joint axis when the target
    is closer to it than MIN_LEVER_MM (its turn about that axis then has no lever)."""
    if math.hypot(p[0], p[1]) < MIN_LEVER_MM:
        return np.array([0.0, 0.0, p[2]])
    return np.asarray(p, dtype=float)


def _design(model: _Model, J: Array) -> Array:
    """(rows n, p) the Jacobian J (n, rows, p) for the rank tests: orientation rows as arc at
    ANGLE_SCALE_MM (so a rad weighs like the angle columns' scale), a point's orientation rows
    zero."""
    if not model.pose:
        return J.reshape(-1, J.shape[2])
    Jd = J.copy()
    Jd[:, 3:] *= np.where(model.pose_mask, ANGLE_SCALE_MM, 0.0)[:, None, None]
    return Jd.reshape(-1, J.shape[2])


def _structure(
    session: TrackerSession,
    cand: NDArray[np.int64],
    compliance: TrackerCompliance | None,
    target: Array | None = None,
) -> tuple[
    NDArray[np.int64], TrackerCompliance | None, Identifiability, Callable[[], dict[str, str]]
]:
    """The identified errors among ``cand``, the compliance with the coefficients the data
    support, the analysis, and a function saying why each other one is held (only the final
    analysis's is asked)."""
    if compliance is not None and compliance.harmonics and compliance.harmonic_prior_rad:
        # the harmonics under a prior are fixed by it: the structure is that of the rest
        keep, comp, ident, why = _structure(session, cand, compliance.without_harmonics(), target)
        base = compliance.without_harmonics() if comp is None else comp
        return keep, replace(base, harmonics=compliance.harmonics), ident, why
    p = session.target_frameN_mm if target is None else target
    s_a = replace(session, target_frameN_mm=_analysis_target(np.asarray(p, dtype=float)))
    model = _Model(s_a, cand, compliance)
    k, mc = model.k, model.mc
    _, J0 = model.evaluate(_initial_state(model, s_a))
    names = _names(model, compliance)
    scale = _scale(model)
    preferred = default_error_mask(session.robot.mdh).ravel()[cand]
    err_order = np.concatenate([np.flatnonzero(preferred), np.flatnonzero(~preferred)])
    # the tool and the frame first (never dropped), then the errors, then the compliances
    priority = np.concatenate([np.arange(k + mc, model.n_unknowns), err_order, k + np.arange(mc)])
    droppable = np.arange(model.n_unknowns) < k + mc
    # The analysis needs only the normal matrix: the (p, p) triangle of a QR factorisation has
    # the same one, and costs a fraction of the (rows n, p) Jacobian in every product after it.
    Jc: Array = np.asarray(np.linalg.qr(_design(model, J0), mode="r"), dtype=float)
    ident = analyse(Jc, names, scale, priority, droppable)
    dropped = set(ident.unidentifiable)
    keep = np.array(
        [j for j, n in zip(cand, names[:k], strict=True) if n not in dropped], dtype=np.int64
    )
    comp = compliance
    if compliance is not None and any(n in dropped for n in names[k : k + mc]):
        comp = compliance.holding([n for n in names[k : k + mc] if n in dropped])
    # Weak directions among the kept unknowns only (the full analysis names dropped ones too).
    cols = [i for i, n in enumerate(names) if n not in dropped]
    kept_names = [names[i] for i in cols]
    ident.weak_directions = analyse(Jc[:, cols], kept_names, scale[cols]).weak_directions
    return keep, comp, ident, lambda: _left_out(Jc / scale, names, dropped)


def _free_basis(model: _Model, s: _State, scale: Array) -> Array | None:
    """Basis of the directions the readings fix (None: all): a frame or tool combination the
    data leave free is not moved (the minimum-norm step)."""
    _, J = model.evaluate(s)
    Jn = _design(model, J) / scale
    # the coefficients under a prior are always fixed (by it); the rest by the data
    cols = np.setdiff1d(np.arange(model.n_unknowns), model.prior_idx)
    Jn = Jn[:, cols]
    lam, V = np.linalg.eigh(Jn.T @ Jn)  # ascending; singular values are their roots
    sv = np.sqrt(np.maximum(lam, 0.0))
    if sv[0] > 1e-9 * sv[-1]:
        return None
    Vk = V[:, sv > 1e-9 * sv[-1]]
    out = np.zeros((model.n_unknowns, Vk.shape[1] + len(model.prior_idx)))
    out[cols, : Vk.shape[1]] = Vk
    out[model.prior_idx, Vk.shape[1] :] = np.eye(len(model.prior_idx))
    return out


def _fit_set(
    session: TrackerSession,
    keep: NDArray[np.int64],
    compliance: TrackerCompliance | None,
    previous: _Fit | None,
    white: Array,
    max_iterations: int,
) -> _Fit:
    """Fit the errors ``keep`` (from the nominal start, or from a previous fit's tool and
    frame)."""
    model = _Model(session, keep, compliance)
    s = _initial_state(model, session)
    if previous is not None:
        ps = previous.state
        s = _State(np.zeros(model.k), np.zeros(model.mc), ps.p.copy(), ps.Rt, ps.R, ps.t)
    scale = _scale(model)
    P = _free_basis(model, s, scale)
    return _lm(model, s, white, P, scale, max_iterations, _prior_weight(model, white))


def _left_out(Jn: Array, names: list[str], dropped: set[str]) -> dict[str, str]:
    """For each held error, the kept unknowns it equals (a least-squares combination)."""
    kept = [j for j, n in enumerate(names) if n not in dropped]
    out = {}
    for name in sorted(dropped, key=names.index):
        j = names.index(name)
        coef, *_ = np.linalg.lstsq(Jn[:, kept], Jn[:, j], rcond=None)
        top = np.argsort(-np.abs(coef))[:3]
        combo = " ".join(f"{coef[t]:+.2f} {names[kept[t]]}" for t in top if abs(coef[t]) > 1e-3)
        out[name] = f"equals {combo}" if combo else "does not move the target"
    return out


def _result(
    session: TrackerSession,
    model: _Model,
    compliance: TrackerCompliance | None,
    names: list[str],
    fit: _Fit,
    ident: Identifiability,
    left_out: dict[str, str],
    weighted: bool,
    robust: RobustReport | None,
    lever_mm: float,
) -> TrackerResult:
    s = fit.state
    keep = model.sel
    # a point's orientation rows carry no weight: they are not equations
    live = np.abs(fit.J).sum(axis=1) > 0
    J, rw = fit.J[live], fit.rw[live]
    m, p = J.shape
    dof = m - p
    rss = float(rw @ rw)
    factor = rss / dof if dof > 0 else float("nan")
    try:
        cov = np.linalg.inv(J.T @ J) * factor
        std = np.sqrt(np.maximum(cov.diagonal(), 0.0))
    except np.linalg.LinAlgError:
        std = np.full(p, np.nan)
    mdh = session.robot.mdh.ravel().copy()
    mdh[keep] += s.e
    robot = session.robot.with_mdh(mdh.reshape(session.robot.mdh.shape))
    all_names = error_names(session.robot.n_joints)
    errors = {all_names[j]: float(v) for j, v in zip(keep, s.e, strict=True)}
    warnings = []
    if not fit.success:
        warnings.append(f"solver did not converge: {fit.message}")
    warnings.extend(
        f"weakly identifiable combination (noise amplified): {wd}" for wd in ident.weak_directions
    )
    if dof <= 0:
        warnings.append("no spare equations: the residual cannot estimate the noise")
    rot = None
    if model.pose:
        rot = fit.residual[:, 3:].copy()
        rot[~session.pose_mask] = np.nan
    return TrackerResult(
        robot=robot,
        nominal=session.robot,
        T_base_I=inv_T(make_T(s.R, s.t)),
        target_frameN_mm=s.p.copy(),
        target_initial_frameN_mm=np.asarray(session.target_frameN_mm, dtype=float).copy(),
        names=names,
        std_errors=std,
        errors=errors,
        identified=names,
        left_out=left_out,
        identifiability=ident,
        residual_I_mm=fit.residual[:, :3].copy(),
        weighted=weighted,
        robust=robust,
        variance_factor=factor,
        success=fit.success,
        message=fit.message,
        iterations=fit.iterations,
        warnings=warnings,
        R_frameN_probe=s.Rt.copy() if model.pose else None,
        residual_rot_rad=rot,
        compliance=compliance if model.mc else None,
        compliance_c=s.c.copy(),
        orientation_lever_mm=lever_mm,
    )
