"""``multical.calibrate``: a session in, a :class:`CalibrationResult` out."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dposv
from scipy.stats import chi2

from multical.identify.identifiability import coupled_pairs
from multical.identify.initial import InitialFrame
from multical.identify.noise import NoiseModel
from multical.identify.parameters import POSE_NAMES, default_error_mask, error_names
from multical.identify.result import CalibrationResult
from multical.identify.solver import MIN_LEVER_MM, SolverOptions, solve
from multical.kinematics.transforms import make_T
from multical.measurement.errors import InputError
from multical.measurement.session import Session, load_session
from multical.observability.indices import observability_from_singular_values

Array = NDArray[np.float64]


def _spd_inverse(A: Array) -> Array:
    """Inverse of a symmetric positive definite matrix: one Cholesky solve against I (dposv)."""
    _, inv, info = dposv(A, np.eye(A.shape[0]))
    if info == 0:
        return np.asarray(inv)
    return np.asarray(np.linalg.pinv(A), dtype=float)


def _resolve_mask(session: Session, parameters: Any) -> NDArray[np.bool_]:
    N = session.robot.n_joints
    if parameters is None or parameters == "default":
        return default_error_mask(session.tcp_mdh).ravel()
    all_names = error_names(N)
    if parameters == "all":
        return np.ones(5 * N, dtype=bool)
    if isinstance(parameters, np.ndarray) and parameters.dtype == bool:
        if parameters.size != 5 * N:
            raise InputError("parameters", f"mask has {parameters.size} entries; expected {5 * N}")
        return parameters.ravel().copy()
    mask = np.zeros(5 * N, dtype=bool)
    for name in parameters:
        if name not in all_names:
            raise InputError(
                "parameters", f"unknown error {name!r}; names look like 'dtheta2', 'da1'"
            )
        mask[all_names.index(name)] = True
    return mask


def calibrate(
    session: Session | str | dict[str, Any],
    *,
    parameters: Any = None,
    noise: NoiseModel | None = None,
    initial_frame: InitialFrame = "kabsch",
    max_iterations: int = 100,
    linear_step: bool = True,
) -> CalibrationResult:
    """Identify the robot's MDH errors and the device pose ``T_base_W`` from a session.

    parameters : ``None``/``"default"`` (the minimal complete set, 21 for the TX90),
        ``"all"`` (all 5N, for diagnosis: the rank test then names what cannot be identified),
        a list of names (``"dtheta2"``) or a (5N,) boolean mask;
    noise : a :class:`NoiseModel` for weighted least squares (default: unweighted);
    initial_frame : ``"kabsch"`` (default) or ``"eq4"`` (the paper's affine start).
    """
    if not isinstance(session, Session):
        session = load_session(session)
    mask = _resolve_mask(session, parameters)
    N = session.robot.n_joints
    names = [n for n, m in zip(error_names(N), mask, strict=True) if m] + list(POSE_NAMES)
    options = SolverOptions(
        max_iterations=max_iterations,
        initial_frame=initial_frame,
        noise=noise,
        linear_step=linear_step,
    )
    out = solve(
        session.tcp_mdh,
        mask,
        session.joints_rad,
        session.p_W_mm,
        session.position_index,
        names,
        options,
    )
    ident = out.identifiability
    m, p = out.J.shape
    warnings: list[str] = []

    # Covariance in the identified subspace, lifted back; unidentified parameters get NaN.
    if ident.basis is None:
        cov_unit = _spd_inverse(out.J.T @ out.J)
    else:
        Jr = out.J @ ident.basis
        cov_unit = ident.basis @ _spd_inverse(Jr.T @ Jr) @ ident.basis.T
    dof = m - ident.rank
    rss = float(out.r @ out.r)
    if noise is None:
        sigma2 = rss / dof if dof > 0 else float("nan")
        cov = cov_unit * sigma2
        sigma_mm = float(np.sqrt(sigma2)) if dof > 0 else float("nan")
    else:
        cov = cov_unit  # absolute: the noise model sets the scale
        sigma_mm = float(np.sqrt(np.mean(out.residual_mm**2)))
        if dof > 0:
            lo, hi = chi2.ppf([0.0005, 0.9995], dof)
            if not lo <= rss <= hi:
                warnings.append(
                    f"the noise model does not fit the residuals (chi-square {rss:.1f} for {dof} "
                    f"degrees of freedom, expected {lo:.0f}-{hi:.0f}); "
                    "standard errors assume it does"
                )
    d = np.sqrt(np.clip(np.diag(cov), 0, None))
    std = d.copy()
    if ident.unidentifiable or ident.unfixed:
        unident = set(ident.unidentifiable) | set(ident.unfixed)
        std[[i for i, name in enumerate(names) if name in unident]] = np.nan
    inv_d = np.divide(1.0, d, out=np.zeros_like(d), where=d > 0)
    corr = cov * inv_d[:, None] * inv_d[None, :]  # unidentified rows and columns are 0
    np.fill_diagonal(corr, 1.0)

    if len(out.blind_axes_W):
        axes = "; ".join(f"({a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f})" for a in out.blind_axes_W)
        warnings.append(
            f"the readings do not spread enough (< {MIN_LEVER_MM:g} mm RMS) to fix the device's "
            f"orientation about {len(out.blind_axes_W)} axis/axes of W: {axes}; measure at "
            "more mounting positions, at least three not on one line"
        )
    if len(np.unique(session.position_index)) < 3:
        warnings.append(
            f"all readings come from {len(np.unique(session.position_index))} mounting "
            "position(s): the device pose and the errors are only partly separable, and the "
            "model may not hold away from the measured points; use at least three positions"
        )
    if not ident.full_rank:
        warnings.append(
            f"the configurations identify only {ident.rank} of {p} unknowns; not identifiable "
            f"(left at nominal): {', '.join(ident.unidentifiable) or 'see combinations'}; "
            f"unidentified combinations: {'; '.join(ident.null_directions)}"
        )
    for wd in ident.weak_directions:
        warnings.append(f"weakly identifiable combination (noise amplified): {wd}")
    pairs = coupled_pairs(corr, names)
    for a, b, rho in pairs[:10]:
        warnings.append(
            f"{a} and {b} are coupled (correlation {rho:+.3f}); their split is uncertain"
        )
    if dof <= 0:
        warnings.append("no spare equations: the residual cannot estimate the noise")
    if not out.success:
        warnings.append(f"solver did not converge: {out.message}")

    # From the identification Jacobian at the nominal model, scaled by physical_scale (angles
    # as arc length at ANGLE_SCALE_MM): the figure a configuration plan is judged by.
    obs = observability_from_singular_values(ident.singular_values, session.n_readings)
    cal_tcp = session.tcp_mdh.ravel().copy()
    cal_tcp[mask] += out.errors
    cal_flange = session.rod.flange_mdh(cal_tcp.reshape(N, 5))
    x = np.concatenate([out.errors, np.zeros(6)])
    return CalibrationResult(
        robot=session.robot.with_mdh(cal_flange),
        nominal=session.robot,
        rod=session.rod,
        T_base_W=make_T(out.R_base_W, out.t_base_W_mm),
        names=names,
        x=x,
        std_errors=std,
        correlation=corr,
        residual_mm=out.residual_mm,
        observability=obs,
        rank=ident.rank,
        sigma_mm=sigma_mm,
        success=out.success,
        message=out.message,
        iterations=out.iterations,
        cost=0.5 * rss,
        warnings=warnings,
        coupled=pairs,
        options={
            "parameters": "custom"
            if parameters not in (None, "default", "all")
            else (parameters or "default"),
            "initial_frame": initial_frame,
            "weighted": noise is not None,
            "noise": None if noise is None else vars(noise),
        },
    )
