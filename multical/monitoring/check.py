"""Evaluation of a single-point accuracy check (docs/monitoring.md).

A check is k readings with the device at its home mounting position: the robot drives the ball
to the home datum in k orientations (the check targets) and the sensors read the ball centre's
displacement from the datum, along W's axes. The baseline is the same k targets measured right
after the calibration. The deviation of target i is ``delta_i = d_i - d0_i`` (W, mm). It is split
into a common translation ``c = mean_i delta_i`` (the device or fixture moved: every target
sees the same offset) and the orientation-dependent remainder ``r_i = delta_i - c`` (the robot
drifted: a geometric error moves the ball differently for each orientation). A robot drift
also has a mean; with the calibrated model (:class:`CheckModel`) the drift parameters are
fitted to the remainder and their mean is taken out of ``c``, leaving the device's translation
``t``. Each cause is compared with its threshold and with its noise floor (chi-square on the
sensor noise), so that sensor noise alone does not classify as a cause.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from multical.identify.parameters import ANGLE_SCALE_MM, is_angle
from multical.identify.result import CalibrationResult
from multical.kinematics.mdh import fk_tcp, parameter_names, tcp_jacobian
from multical.measurement.errors import InputError

Array = NDArray[np.float64]
Cause = Literal["ok", "device_moved", "robot_drift", "both"]


@dataclass(frozen=True)
class CheckReadings:
    """The k readings of one check (or of its baseline), in check-target order.

    joints_deg : (k, N) joint angles as reached, degrees;
    displacement_mm : (k, 3) sensor readings about the home datum, along W's axes, mm.
    """

    joints_deg: Array
    displacement_mm: Array

    @classmethod
    def of(cls, joints_deg: ArrayLike, displacement_mm: ArrayLike, name: str) -> CheckReadings:
        """Validated readings; ``name`` is the argument named in errors."""
        q = np.array(joints_deg, dtype=float)
        d = np.array(displacement_mm, dtype=float)
        if q.ndim != 2 or len(q) == 0:
            raise InputError(f"{name}.joints_deg", f"has shape {q.shape}; expected (k, N), deg")
        if d.shape != (len(q), 3):
            raise InputError(
                f"{name}.displacement_mm",
                f"has shape {d.shape}; expected ({len(q)}, 3): one W reading per target, mm",
            )
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(d))):
            raise InputError(name, "contains non-finite values; drop or repeat those readings")
        q.flags.writeable = d.flags.writeable = False
        return cls(q, d)


DEFAULT_DRIFT_PARAMETERS = ("theta2", "theta3", "theta4", "theta5", "theta6", "a2", "d4")
"""MDH parameters that drift in service (joint zeros, thermal growth of the arm links). theta1
is left out: at one point its drift turns the TCP about axis 1 by the same amount for every
orientation, a pure translation, which a single mounting cannot tell from a moved device."""


@dataclass(frozen=True)
class CheckModel:
    """The calibrated model: it separates the robot's share of the common translation.

    tcp_mdh : (N, 5) calibrated TCP model (``CalibrationResult.tcp_mdh``), mm / rad;
    T_base_W : (4, 4) identified device pose (``CalibrationResult.T_base_W``), mm;
    drift_parameters : names (``theta2``, ``a2`` ... as in
        :func:`multical.kinematics.mdh.parameter_names`) of the MDH parameters a drift is
        fitted on.
    """

    tcp_mdh: Array
    T_base_W: Array
    drift_parameters: tuple[str, ...] = DEFAULT_DRIFT_PARAMETERS

    @classmethod
    def from_result(
        cls, result: CalibrationResult, drift_parameters: tuple[str, ...] | None = None
    ) -> CheckModel:
        """The model of a calibration result (its geometry; a compliant result's compliance is
        left out, it changes the ball by microns between targets reached twice)."""
        return cls(
            np.array(result.tcp_mdh, dtype=float),
            np.array(result.T_base_W, dtype=float),
            DEFAULT_DRIFT_PARAMETERS if drift_parameters is None else tuple(drift_parameters),
        )

    def __post_init__(self) -> None:
        mdh, T = np.asarray(self.tcp_mdh), np.asarray(self.T_base_W)
        if mdh.ndim != 2 or mdh.shape[1] != 5:
            raise InputError("model.tcp_mdh", f"has shape {mdh.shape}; expected (N, 5) MDH rows")
        if T.shape != (4, 4):
            raise InputError("model.T_base_W", f"has shape {T.shape}; expected (4, 4), mm")

    def drift_scale(self) -> Array:
        """(m,) ANGLE_SCALE_MM for angular drift parameters, 1 for lengths: ``J / scale`` is the
        ball's motion per mm of parameter (angles as arc at 1 m). Validates the names."""
        N = np.asarray(self.tcp_mdh).shape[0]
        names = parameter_names(N)
        unknown = [n for n in self.drift_parameters if n not in names]
        if unknown:
            raise InputError(
                "model.drift_parameters",
                f"has unknown names {unknown}; use MDH parameter names such as {names[5:8]}",
            )
        angle = is_angle(N)
        return np.array(
            [ANGLE_SCALE_MM if angle[names.index(n)] else 1.0 for n in self.drift_parameters]
        )

    def drift_jacobian_W(self, joints_deg: Array) -> Array:
        """(k, 3, m) ball motion in W (mm) per drift parameter (mm or rad) at joints_deg (k, N)."""
        mdh = np.asarray(self.tcp_mdh, dtype=float)
        self.drift_scale()
        names = parameter_names(mdh.shape[0])
        cols = [names.index(n) for n in self.drift_parameters]
        J = tcp_jacobian(mdh, np.deg2rad(joints_deg))[1][:, :, cols]  # (k, 3, m) base frame
        R_W_base = np.asarray(self.T_base_W, dtype=float)[:3, :3].T
        return np.einsum("ab,kbm->kam", R_W_base, J)


@dataclass(frozen=True)
class CheckEvaluation:
    """What a check says about the robot and the device. Vectors in W, mm.

    deviation_mm : (k, 3) each target's deviation from its baseline reading;
    deviation_norm_mm : (k,) its length;
    spread_mm : RMS distance of the k ball centres from their mean (the readings should
        coincide at the datum: the model's orientation-dependent error now);
    baseline_spread_mm : the same for the baseline;
    mean_deviation_mm : (3,) mean deviation over the targets;
    remainder_rms_mm : RMS over targets of ``|delta_i - mean|``, the orientation-dependent part;
    device_translation_mm : (3,) the common translation attributed to the device: the mean
        deviation less the robot drift's own mean (fitted with the model; without a model the
        whole mean);
    device_offset_mm : its length;
    robot_deviation_mm : (k, 3) the robot's part of each deviation, ``delta_i - t``;
    tcp_error_mm : (k,) its length: the estimated change of the TCP position error at each
        target since the baseline;
    robot_drift_mm : RMS of tcp_error_mm;
    tcp_error_max_mm : max of tcp_error_mm;
    model_error_mm : (k,) or None: with a model and ``home_W_mm``, the calibrated model's TCP
        position error at each target now, ``|T_W_base f(q_i) - (P_home + d_i - t)|`` (the
        device's translation removed): the baseline's residual plus the drift;
    drift_estimate : fitted drift parameters by name (mm, rad); empty without a model;
    device_floor_mm, robot_floor_mm : the values device_offset_mm and remainder_rms_mm stay
        under from sensor noise alone with probability ``1 - false_alarm_rate``;
    device_moved, robot_drift : each cause above its threshold and significant against noise;
    cause : "ok", "device_moved", "robot_drift" or "both".
    """

    deviation_mm: Array
    deviation_norm_mm: Array
    spread_mm: float
    baseline_spread_mm: float
    mean_deviation_mm: Array
    remainder_rms_mm: float
    device_translation_mm: Array
    device_offset_mm: float
    robot_deviation_mm: Array
    tcp_error_mm: Array
    robot_drift_mm: float
    tcp_error_max_mm: float
    model_error_mm: Array | None
    drift_estimate: dict[str, float]
    device_floor_mm: float
    robot_floor_mm: float
    device_moved: bool
    robot_drift: bool
    cause: Cause

    def as_dict(self) -> dict[str, object]:
        """Plain floats and lists (mm, rad) for storage and the API."""
        out: dict[str, object] = {}
        for key, value in self.__dict__.items():
            out[key] = value.tolist() if isinstance(value, np.ndarray) else value
        return out


def noise_floors(k: int, sensor_sigma_mm: float, false_alarm_rate: float) -> tuple[float, float]:
    """Noise floors (mean, remainder) of a check with k targets and no model, mm.

    Each deviation differences two readings, so per axis it carries variance ``2 s^2``. The
    mean of k has ``2 s^2 / k``: ``|c|^2 k / (2 s^2)`` is chi-square with 3 degrees of freedom.
    The remainder sums ``3 (k - 1)`` independent squares: ``sum |r_i|^2 / (2 s^2)`` is
    chi-square with ``3 (k - 1)``. The floors are the ``1 - false_alarm_rate`` quantiles of
    ``|c|`` and of the remainder's RMS ``sqrt(sum |r_i|^2 / k)``.
    """
    if not 0.0 < false_alarm_rate < 1.0:
        raise InputError("false_alarm_rate", f"is {false_alarm_rate}; give a probability in (0, 1)")
    var = 2.0 * sensor_sigma_mm**2
    device = float(np.sqrt(var / k * chi2.ppf(1.0 - false_alarm_rate, 3)))
    if k < 2:
        return device, float("inf")
    robot = float(np.sqrt(var / k * chi2.ppf(1.0 - false_alarm_rate, 3 * (k - 1))))
    return device, robot


def _rms_about_mean(p: Array) -> float:
    return float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1))))


def _check_arguments(
    baseline: CheckReadings,
    readings: CheckReadings,
    device_threshold_mm: float,
    robot_threshold_mm: float,
    sensor_sigma_mm: float,
) -> None:
    k = len(readings.displacement_mm)
    if baseline.displacement_mm.shape != readings.displacement_mm.shape:
        raise InputError(
            "readings",
            f"has {k} targets but the baseline has {len(baseline.displacement_mm)}; "
            "measure the check's targets in the baseline's order",
        )
    if baseline.joints_deg.shape != readings.joints_deg.shape:
        raise InputError(
            "readings.joints_deg",
            f"has shape {readings.joints_deg.shape}; the baseline has {baseline.joints_deg.shape}",
        )
    if k < 2:
        raise InputError("readings", "has one target; a check needs k >= 2 orientations")
    for name, v in (
        ("device_threshold_mm", device_threshold_mm),
        ("robot_threshold_mm", robot_threshold_mm),
    ):
        if not (np.isfinite(v) and v >= 0):
            raise InputError(name, f"is {v}; give a threshold >= 0 in mm")
    if not (np.isfinite(sensor_sigma_mm) and sensor_sigma_mm > 0):
        raise InputError("sensor_sigma_mm", f"is {sensor_sigma_mm}; give the sensor sd > 0, mm")


def _translation_operator(G: Array, rcond: float) -> tuple[Array, Array]:
    """``L`` (3, 3k) with ``t = L delta_flat``, and ``P`` (m, 3k) with ``drift = P delta_flat``.

    G : (k, 3, m) scaled drift Jacobian in W. The drift is fitted on the centred Jacobian (the
    mean deviation carries the unknown translation, so only differences between targets
    inform it); the device translation is the mean deviation less the drift's mean.
    """
    k, _, m = G.shape
    mean_op = np.tile(np.eye(3), (1, k)) / k
    if m == 0:
        return mean_op, np.zeros((0, 3 * k))
    Gc = (G - G.mean(axis=0)).reshape(3 * k, m)
    P = np.linalg.pinv(Gc, rcond=rcond)
    return mean_op - G.mean(axis=0) @ P, P


def evaluate_check(
    baseline: CheckReadings,
    readings: CheckReadings,
    *,
    device_threshold_mm: float,
    robot_threshold_mm: float,
    sensor_sigma_mm: float = 0.003,
    false_alarm_rate: float = 1e-3,
    model: CheckModel | None = None,
    home_W_mm: ArrayLike | None = None,
    rcond: float = 1e-3,
) -> CheckEvaluation:
    """Evaluate a check against its baseline (same k targets, same order).

    baseline, readings : :class:`CheckReadings` with (k, N) joints_deg and (k, 3)
        displacement_mm in W; device_threshold_mm / robot_threshold_mm : smallest device
        translation / robot drift (RMS over targets) that counts as a cause, mm;
    sensor_sigma_mm : per-axis standard deviation of one sensor reading, mm;
    false_alarm_rate : probability that sensor noise alone makes a cause significant;
    model : the calibrated model. With it (i) each baseline reading is moved by the model's
        prediction of the ball's motion from the baseline joints to the joints reached now,
        ``R_W_base (f(q_i) - f(q0_i))``, so a target reached differently does not read as
        drift, and (ii) the drift parameters are fitted to the orientation-dependent part so
        the robot's own share of the mean deviation is not blamed on the device. Without it
        the whole mean deviation is the device's (robot drift then also raises it);
    home_W_mm : (3,) datum of the home mounting in W, mm (the fixture table's row): with a
        model, also the model's absolute TCP error at each target (``model_error_mm``);
    rcond : singular values of the scaled, centred drift Jacobian below ``rcond`` times the
        largest are not fitted (they would turn noise into a translation).
    """
    _check_arguments(baseline, readings, device_threshold_mm, robot_threshold_mm, sensor_sigma_mm)
    k = len(readings.displacement_mm)
    expected = baseline.displacement_mm
    G = np.zeros((k, 3, 0))
    names: tuple[str, ...] = ()
    scale = np.zeros(0)
    model_tcp_W: Array | None = None
    if model is not None:
        T_base_W = np.asarray(model.T_base_W, dtype=float)
        R_W_base = T_base_W[:3, :3].T
        mdh = np.asarray(model.tcp_mdh, dtype=float)
        if readings.joints_deg.shape[1] != mdh.shape[0]:
            raise InputError(
                "readings.joints_deg",
                f"has {readings.joints_deg.shape[1]} joints; the model has {mdh.shape[0]}",
            )
        f_now = fk_tcp(mdh, np.deg2rad(readings.joints_deg))
        moved = f_now - fk_tcp(mdh, np.deg2rad(baseline.joints_deg))
        expected = expected + moved @ R_W_base.T
        model_tcp_W = (f_now - T_base_W[:3, 3]) @ R_W_base.T
        names = model.drift_parameters
        scale = model.drift_scale()
        G = model.drift_jacobian_W(readings.joints_deg) / scale  # per mm of arc at 1 m
    delta = readings.displacement_mm - expected
    mean = delta.mean(axis=0)
    remainder = delta - mean
    remainder_rms = float(np.sqrt(np.mean(np.sum(remainder**2, axis=1))))
    L, P = _translation_operator(G, rcond)
    t = L @ delta.ravel()
    drift = (P @ delta.ravel()) / scale if len(names) else np.zeros(0)
    robot_dev = delta - t
    tcp_error = np.linalg.norm(robot_dev, axis=1)
    model_error: Array | None = None
    if home_W_mm is not None:
        home = np.asarray(home_W_mm, dtype=float)
        if home.shape != (3,) or not np.all(np.isfinite(home)):
            raise InputError("home_W_mm", f"has shape {home.shape}; expected (3,) in W, mm")
        if model_tcp_W is None:
            raise InputError("home_W_mm", "needs the model; pass model=CheckModel(...) too")
        ball_W = home + readings.displacement_mm - t
        model_error = np.linalg.norm(model_tcp_W - ball_W, axis=1)

    # Significance against sensor noise: t ~ N(0, 2 s^2 L L^T); the remainder as noise_floors.
    q = 1.0 - false_alarm_rate
    _, robot_floor = noise_floors(k, sensor_sigma_mm, false_alarm_rate)
    cov_t = 2.0 * sensor_sigma_mm**2 * (L @ L.T)
    device_stat = float(t @ np.linalg.solve(cov_t, t))
    device_floor = float(np.sqrt(np.linalg.eigvalsh(cov_t).max() * chi2.ppf(q, 3)))
    robot_stat = float(np.sum(remainder**2) / (2.0 * sensor_sigma_mm**2))
    device_offset = float(np.linalg.norm(t))
    robot = float(np.sqrt(np.mean(tcp_error**2)))
    device_moved = device_offset > device_threshold_mm and device_stat > chi2.ppf(q, 3)
    robot_drift = robot > robot_threshold_mm and robot_stat > chi2.ppf(q, 3 * (k - 1))
    cause: Cause = (
        "both"
        if device_moved and robot_drift
        else "device_moved"
        if device_moved
        else "robot_drift"
        if robot_drift
        else "ok"
    )
    return CheckEvaluation(
        deviation_mm=delta,
        deviation_norm_mm=np.linalg.norm(delta, axis=1),
        spread_mm=_rms_about_mean(readings.displacement_mm),
        baseline_spread_mm=_rms_about_mean(baseline.displacement_mm),
        mean_deviation_mm=mean,
        remainder_rms_mm=remainder_rms,
        device_translation_mm=t,
        device_offset_mm=device_offset,
        robot_deviation_mm=robot_dev,
        tcp_error_mm=tcp_error,
        robot_drift_mm=robot,
        tcp_error_max_mm=float(tcp_error.max()),
        model_error_mm=model_error,
        drift_estimate={n: float(v) for n, v in zip(names, drift, strict=True)},
        device_floor_mm=device_floor,
        robot_floor_mm=robot_floor,
        device_moved=bool(device_moved),
        robot_drift=bool(robot_drift),
        cause=cause,
    )
