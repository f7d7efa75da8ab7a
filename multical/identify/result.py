"""The calibration result (``multical.result/1``): what was identified, how well, and caveats."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from multical.identify.parameters import error_names, physical_scale
from multical.identify.prediction import (
    PredictedAccuracy,
    TaskVolume,
    predict_from_covariance,
    task_jacobian,
)
from multical.kinematics.mdh import fk_tcp, mdh_from_rows, mdh_to_rows
from multical.measurement.errors import InputError
from multical.observability.indices import Observability
from multical.robots.model import Robot
from multical.robots.rod import Rod

Array = NDArray[np.float64]
RESULT_FORMAT = "multical.result/1"


@dataclass
class CalibrationResult:
    """Outcome of :func:`multical.calibrate`, shaped like ``scipy.optimize.OptimizeResult``.

    robot : the calibrated robot (flange model, joint limits of the nominal);
    nominal : the robot as given in the session; rod : the measuring rod;
    T_base_W : (4, 4) identified device pose, mm;
    names : the k + 6 unknowns (MDH errors then the W pose increments);
    x : (k + 6,) identified values (errors in mm / rad; pose increments are 0 at the solution
        by construction and listed for their standard errors);
    std_errors : (k + 6,) one-sigma standard errors, NaN for unidentified directions;
    correlation : (k + 6, k + 6) parameter correlation matrix;
    residual_mm : (n, 3) measurement residuals at the solution, ``f(q, e) - T_base_W p_W``.
    """

    robot: Robot
    nominal: Robot
    rod: Rod
    T_base_W: Array
    names: list[str]
    x: Array
    std_errors: Array
    correlation: Array
    residual_mm: Array
    observability: Observability
    rank: int
    sigma_mm: float
    success: bool
    message: str
    iterations: int
    cost: float
    warnings: list[str] = field(default_factory=list)
    coupled: list[tuple[str, str, float]] = field(default_factory=list)
    options: dict[str, Any] = field(default_factory=dict)
    stored_residuals: dict[str, float] | None = None
    """Residual statistics read from a result file (the per-reading residuals are not kept)."""
    compliance: dict[str, Any] | None = None
    """The compliant model's block (joint compliance, rod sag; see
    :mod:`multical.identify.compliance`), None for the geometric model."""

    @property
    def tcp_mdh(self) -> Array:
        """(N, 5) calibrated TCP model (rod folded into the last link)."""
        return self.rod.tcp_mdh(self.robot.mdh)

    @property
    def errors(self) -> dict[str, float]:
        """Identified MDH errors by name (mm, rad)."""
        k = len(self.names) - 6
        return {n: float(v) for n, v in zip(self.names[:k], self.x[:k], strict=True)}

    def residual_stats(self) -> dict[str, float]:
        if len(self.residual_mm) == 0 and self.stored_residuals is not None:
            return dict(self.stored_residuals)
        d = np.linalg.norm(self.residual_mm, axis=1)
        return {
            "rms_mm": float(np.sqrt(np.mean(d**2))),
            "mean_mm": float(d.mean()),
            "max_mm": float(d.max()),
            "sigma_mm": float(self.sigma_mm),
            "n_readings": len(d),
        }

    def predict(self, joints_deg: ArrayLike) -> Array:
        """TCP (n, 3) in the base frame, mm, for joints_deg (n, N) with the calibrated model."""
        q = np.atleast_2d(np.asarray(joints_deg, dtype=float))
        if q.shape[1] != self.robot.n_joints:
            raise InputError(
                "joints_deg",
                f"has {q.shape[1]} columns; the robot has {self.robot.n_joints} joints",
            )
        if not np.all(np.isfinite(q)):
            raise InputError("joints_deg", "contains non-finite values")
        return self.model_tcp_mm(np.deg2rad(q))

    def model_tcp_mm(self, q_rad: Array) -> Array:
        """(n, 3) ball centre in the base frame, mm, for encoder angles q_rad (n, N), rad: the
        calibrated geometry, with joint compliance and rod sag when they were identified."""
        if self.compliance is None:
            return fk_tcp(self.tcp_mdh, q_rad)
        from multical.identify.compliance import from_dict

        model, p = from_dict(self.compliance, self.rod)
        return model.evaluate(self.tcp_mdh, q_rad, p, jacobian=False)[0]

    # --- multical.result/1 -------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        k = len(self.names) - 6
        angle = [n.startswith(("dtheta", "dalpha", "dbeta", "W_r")) for n in self.names]

        def shown(v: float, is_angle: bool) -> float | None:
            if not np.isfinite(v):
                return None
            return float(np.rad2deg(v)) if is_angle else float(v)

        return {
            "format": RESULT_FORMAT,
            "robot": {
                "model": self.robot.model,
                "mdh": mdh_to_rows(self.robot.mdh),
                "joint_limits_deg": np.rad2deg(self.robot.joint_limits_rad).tolist(),
            },
            "nominal": {"mdh": mdh_to_rows(self.nominal.mdh)},
            "rod": {
                "l1_mm": self.rod.l1_mm,
                "l2_mm": self.rod.l2_mm,
                "gamma_deg": self.rod.gamma_deg,
            },
            "T_base_W": self.T_base_W.tolist(),
            "errors": [
                {
                    "name": n,
                    "unit": "deg" if angle[i] else "mm",
                    "value": shown(float(self.x[i]), angle[i]),
                    "std_error": shown(float(self.std_errors[i]), angle[i]),
                }
                for i, n in enumerate(self.names[:k])
            ],
            "pose_std_errors": {
                n: shown(float(self.std_errors[k + j]), angle[k + j])
                for j, n in enumerate(self.names[k:])
            },
            "correlation": {"names": self.names, "matrix": np.round(self.correlation, 6).tolist()},
            "coupled": [{"a": a, "b": b, "rho": rho} for a, b, rho in self.coupled],
            "residuals": {
                k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                for k, v in self.residual_stats().items()
            },
            "observability": self.observability.as_dict(),
            "rank": self.rank,
            "solver": {
                "success": self.success,
                "message": self.message,
                "iterations": self.iterations,
                "cost": self.cost,
                "options": self.options,
            },
            "warnings": list(self.warnings),
            "compliance": self.compliance,
            "predicted_accuracy": self._predicted_block(),
        }

    def predicted_accuracy(self, task: TaskVolume | None = None) -> PredictedAccuracy | None:
        """The TCP error this calibration should leave over the task volume (default: the
        whole workspace), from the identified errors' covariance (standard errors and
        correlations; :mod:`multical.identify.prediction`). None when no error has a standard
        error. Unidentified errors (NaN standard error) contribute nothing: the prediction
        covers only what was identified."""
        N = self.nominal.n_joints
        k = len(self.names) - 6
        selected = set(self.names[:k])
        flat = np.array([n in selected for n in error_names(N)])
        std = np.nan_to_num(self.std_errors[:k], nan=0.0)
        if not np.any(std > 0):
            return None
        cov = self.correlation[:k, :k] * np.outer(std, std)
        scale = physical_scale(flat, with_pose=False)
        tcp = self.tcp_mdh
        task = task or TaskVolume.workspace(self.nominal.joint_limits_rad, tcp)
        QJ = task_jacobian(tcp, task, flat)
        return predict_from_covariance(QJ, cov * np.outer(scale, scale))

    def _predicted_block(self) -> dict[str, Any] | None:
        pa = self.predicted_accuracy()
        if pa is None:
            return None
        basis = (
            "the noise model (weighted identification)"
            if self.options.get("weighted")
            else "the residual scatter as white noise (unweighted identification: per-mounting "
            "datum errors are not counted, so this is optimistic; calibrate with a noise model)"
        )
        return {"task_volume": "workspace", "covariance_from": basis, **pa.to_dict()}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1, allow_nan=False))


class _Doc:
    """Typed access into a parsed result document; errors name the field and the file."""

    def __init__(self, doc: Any, where: str) -> None:
        self.doc, self.where = doc, where

    def get(self, path: str) -> Any:
        node = self.doc
        for key in path.split("."):
            if not isinstance(node, dict) or key not in node:
                raise InputError(
                    path, f"is missing from {self.where}; is it a {RESULT_FORMAT} file?"
                )
            node = node[key]
        return node

    def convert(self, path: str, fn: Any) -> Any:
        try:
            return fn(self.get(path))
        except InputError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(path, f"is malformed in {self.where} ({exc})") from None


def load_result(source: str | Path | dict[str, Any]) -> CalibrationResult:
    """Read a ``multical.result/1`` file (or parsed document) back into a result."""
    if isinstance(source, dict):
        doc, where = source, "the result document"
    else:
        where = str(source)
        try:
            doc = json.loads(Path(source).read_text())
        except OSError as exc:
            raise InputError("", f"cannot read result file {where!r}: {exc.strerror}") from None
        except json.JSONDecodeError as exc:
            raise InputError(
                "", f"{where} is not valid JSON (line {exc.lineno}: {exc.msg})"
            ) from None
    if not isinstance(doc, dict) or doc.get("format") != RESULT_FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise InputError("format", f"is {got!r} in {where}; expected {RESULT_FORMAT!r}")
    d = _Doc(doc, where)
    limits = d.convert("robot.joint_limits_deg", lambda v: np.deg2rad(np.asarray(v, dtype=float)))
    model = d.convert("robot.model", str)
    robot = d.convert("robot.mdh", lambda v: Robot(model, mdh_from_rows(v), limits))
    nominal = d.convert("nominal.mdh", lambda v: Robot(model, mdh_from_rows(v), limits))
    rod = d.convert(
        "rod", lambda v: Rod(float(v["l1_mm"]), float(v["l2_mm"]), float(v["gamma_deg"]))
    )
    names = d.convert("correlation.names", lambda v: [str(n) for n in v])
    k = len(names) - 6
    angle = [n.startswith(("dtheta", "dalpha", "dbeta", "W_r")) for n in names]

    def internal(v: float | None, is_angle: bool) -> float:
        if v is None:
            return float("nan")
        return float(np.deg2rad(v)) if is_angle else float(v)

    errors = d.get("errors")
    if not isinstance(errors, list) or len(errors) != k:
        raise InputError("errors", f"in {where} must list {k} errors, one per name")
    x = d.convert("errors", lambda v: [internal(e["value"], angle[i]) for i, e in enumerate(v)])
    se = d.convert(
        "errors", lambda v: [internal(e["std_error"], angle[i]) for i, e in enumerate(v)]
    )
    se += d.convert(
        "pose_std_errors", lambda v: [internal(v[n], angle[k + j]) for j, n in enumerate(names[k:])]
    )
    T = d.convert("T_base_W", lambda v: np.asarray(v, dtype=float).reshape(4, 4))
    return CalibrationResult(
        robot=robot,
        nominal=nominal,
        rod=rod,
        T_base_W=T,
        names=names,
        x=np.asarray(x + [0.0] * 6),
        std_errors=np.asarray(se),
        correlation=d.convert("correlation.matrix", lambda v: np.asarray(v, dtype=float)),
        residual_mm=np.zeros((0, 3)),
        observability=d.convert("observability", Observability.from_dict),
        rank=d.convert("rank", int),
        sigma_mm=d.convert("residuals.sigma_mm", lambda v: float("nan") if v is None else float(v)),
        success=d.convert("solver.success", bool),
        message=d.convert("solver.message", str),
        iterations=d.convert("solver.iterations", int),
        cost=d.convert("solver.cost", float),
        warnings=d.convert("warnings", lambda v: [str(w) for w in v]) if "warnings" in doc else [],
        coupled=[(c["a"], c["b"], float(c["rho"])) for c in doc.get("coupled", [])],
        options=dict(d.get("solver").get("options", {})),
        stored_residuals=d.convert("residuals", dict),
        compliance=doc.get("compliance"),
    )
