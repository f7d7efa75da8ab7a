"""``multical.calibrate``: a session in, a :class:`CalibrationResult` out."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dposv
from scipy.stats import chi2

from multical.identify.compliance import (
    MIN_T,
    CompliantModel,
    default_rod_sag_mm_at_1m,
    preset_masses,
    standard_errors,
    support_problems,
)
from multical.identify.identifiability import coupled_pairs
from multical.identify.initial import InitialFrame
from multical.identify.noise import NoiseModel
from multical.identify.parameters import POSE_NAMES, default_error_mask, error_names
from multical.identify.result import CalibrationResult
from multical.identify.solver import MIN_LEVER_MM, SolveOutput, SolverOptions, solve
from multical.kinematics.transforms import exp_so3, make_T
from multical.measurement.errors import InputError
from multical.measurement.session import Session, load_session
from multical.observability.indices import observability_from_singular_values

if TYPE_CHECKING:
    from multical.simulate.robot import LumpedMass

Array = NDArray[np.float64]


def _spd_inverse(A: Array) -> Array:
    """Inverse of a symmetric positive definite matrix: one Cholesky solve against I (dposv)."""
    _, inv, info = dposv(A, np.eye(A.shape[0]))
    if info == 0:
        return np.asarray(inv)
    return np.asarray(np.linalg.pinv(A), dtype=float)


def _solve_with_restarts(
    session: Session, mask: NDArray[np.bool_], names: list[str], options: SolverOptions
) -> SolveOutput:
    """Solve; when the readings leave W's rotation about one line free (two mounting
    positions), the start's angle about that line is arbitrary and the cost can have several
    minima along it: solve again from the start turned 90, 180 and 270 deg about the line
    (through the readings' centroid) and keep the lowest cost. Measured on the simulation
    study's two-position robots: 2 of 12 fell into a wrong minimum from one start."""

    def run(opts: SolverOptions) -> SolveOutput:
        return solve(
            session.tcp_mdh,
            mask,
            session.joints_rad,
            session.p_W_mm,
            session.position_index,
            names,
            opts,
        )

    out = run(options)
    if not any(n.startswith("W_r") for n in out.identifiability.unfixed):
        return out
    p_W = session.p_W_mm
    centre_W = p_W.mean(axis=0)
    axis_W = np.linalg.svd(p_W - centre_W, full_matrices=False)[2][0]  # the datums' line
    R0, t0 = out.T_initial[:3, :3], out.T_initial[:3, 3]
    best = out
    for angle in (0.5 * np.pi, np.pi, 1.5 * np.pi):
        R = exp_so3(angle * (R0 @ axis_W)) @ R0
        t = R0 @ centre_W + t0 - R @ centre_W
        trial = run(replace(options, initial_T_base_W=make_T(R, t)))
        if float(trial.r @ trial.r) < float(best.r @ best.r):
            best = trial
    return best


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


def compliant_model(
    session: Session,
    model: str,
    identify_rod_sag: bool = False,
    rod_sag_mm_at_1m: float | None = None,
    masses: Sequence[LumpedMass] | None = None,
) -> CompliantModel | None:
    """The compliant model of ``calibrate(model=...)`` for a session; None for "geometric"."""
    if model == "geometric":
        return None
    if model != "compliant":
        raise InputError("model", f"is {model!r}; expected 'geometric' or 'compliant'")
    if session.robot.n_joints < 3:
        raise InputError("model", "'compliant' needs a robot with gravity-loaded joints 2 and 3")
    sag = default_rod_sag_mm_at_1m() if rod_sag_mm_at_1m is None else float(rod_sag_mm_at_1m)
    lumped = preset_masses(session.robot.model) if masses is None else tuple(masses)
    base = CompliantModel(
        session.rod, lumped, rod_sag_mm_at_1m=sag, identify_rod_sag=identify_rod_sag
    )
    return base.with_scale(session.tcp_mdh, session.joints_rad)


def calibrate(
    session: Session | str | dict[str, Any],
    *,
    parameters: Any = None,
    noise: NoiseModel | None = None,
    initial_frame: InitialFrame = "kabsch",
    max_iterations: int = 100,
    linear_step: bool = True,
    model: str = "geometric",
    identify_rod_sag: bool = False,
    rod_sag_mm_at_1m: float | None = None,
    masses: Sequence[LumpedMass] | None = None,
) -> CalibrationResult:
    """Identify the robot's MDH errors and the device pose ``T_base_W`` from a session.

    parameters : ``None``/``"default"`` (the minimal complete set, 21 for the TX90),
        ``"all"`` (all 5N, for diagnosis: the rank test then names what cannot be identified),
        a list of names (``"dtheta2"``) or a (5N,) boolean mask;
    noise : a :class:`NoiseModel` for weighted least squares (default: unweighted);
    initial_frame : ``"kabsch"`` (default) or ``"eq4"`` (the paper's affine start);
    model : ``"geometric"`` (MDH errors only) or ``"compliant"``: also the compliance of the
        gravity-loaded joints 2 and 3 (lumped ``masses``, default the robot preset's) and the
        rod sag, held at ``rod_sag_mm_at_1m`` (default the rod's 0.3 mm) or identified with
        ``identify_rod_sag`` (:mod:`multical.identify.compliance`). Raises InputError when
        the configurations cannot separate these from the geometry.
    """
    if not isinstance(session, Session):
        session = load_session(session)
    mask = _resolve_mask(session, parameters)
    N = session.robot.n_joints
    compliant = compliant_model(session, model, identify_rod_sag, rod_sag_mm_at_1m, masses)
    extra = [] if compliant is None else compliant.names
    names = [n for n, m in zip(error_names(N), mask, strict=True) if m] + extra + list(POSE_NAMES)
    options = SolverOptions(
        max_iterations=max_iterations,
        initial_frame=initial_frame,
        noise=noise,
        linear_step=linear_step,
        compliance=compliant,
    )
    out = _solve_with_restarts(session, mask, names, options)
    held: list[str] = []
    if compliant is not None:
        problems = support_problems(out.J, names, extra)
        if problems:
            raise InputError(
                "model",
                f"'compliant' is not supported by this session: {'; '.join(problems)}; "
                "measure configurations with more varied arm postures or use model='geometric'",
            )
        k_mdh = int(mask.sum())
        cols = k_mdh + np.arange(len(extra))
        se = standard_errors(out.J, out.r, cols, absolute=noise is not None)
        held = compliant.insignificant(out.errors[k_mdh:], se)
        if held:  # hold what the data do not show, and solve again without it
            compliant = compliant.holding(held)
            extra = compliant.names
            names = names[:k_mdh] + extra + list(POSE_NAMES)
            options = replace(options, compliance=compliant)
            out = _solve_with_restarts(session, mask, names, options)
    ident = out.identifiability
    m, p = out.J.shape
    warnings: list[str] = [
        f"{n} is not significant in these data (below {MIN_T:g} standard errors above 0): "
        "held at 0 (rigid joint / straight rod)"
        for n in held
    ]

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
    k_mdh = int(mask.sum())
    cal_tcp[mask] += out.errors[:k_mdh]
    cal_flange = session.rod.flange_mdh(cal_tcp.reshape(N, 5))
    x = np.concatenate([out.errors[:k_mdh], np.zeros(6)])
    compliance_block = None
    if compliant is not None:
        # The result's parameter table stays MDH errors + pose; the compliant model's
        # unknowns (with their standard errors) go in their own block.
        compliance_block = compliant.to_dict(out.errors[k_mdh:], std[k_mdh : k_mdh + len(extra)])
        compliance_block["held"] = held
        keep = np.r_[0:k_mdh, k_mdh + len(extra) : p]
        names, std, corr = [names[i] for i in keep], std[keep], corr[np.ix_(keep, keep)]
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
        compliance=compliance_block,
        options={
            "model": model,
            "parameters": "custom"
            if parameters not in (None, "default", "all")
            else (parameters or "default"),
            "initial_frame": initial_frame,
            "weighted": noise is not None,
            "noise": None if noise is None else vars(noise),
        },
    )
