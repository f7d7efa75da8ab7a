"""The compliant model: joint compliance and rod sag identified with the MDH errors.

The physics is the virtual robot's (:mod:`multical.simulate.robot`): the gravity torque of
lumped link masses turns the compliant joints by ``dq_j = c_j tau_j(q + dq)`` (``c = 1 / k``,
rad per N m), and the rod sags by ``s u(R)`` where ``u`` is :class:`RodSag`'s offset for a
coefficient of 1 mm at 1 m and ``R`` the TCP frame's orientation. The ball centre is

    f(q, e, c, s) = fk_tcp(mdh + e, q + dq) + s u(R(q + dq))

which is linear in ``c`` (to 1e-4: the deflection changes the torque by that fraction of
itself) and exactly linear in ``s``. Analytic Jacobian columns: the MDH columns at the
deflected links; ``d f / d c_j = J_q[:, j] tau_j``; ``d f / d s = u(R)``. The neglected terms
(the torque's change with the deflection, the sag's turn with an MDH angle error) are below
1e-4 of the columns.

Unknowns, after the MDH errors and before the W pose: ``c2, c3`` (one per compliant joint, rad
per N m) or, with lumped masses, ``c2_m1, ...`` (one per joint and unit mass group it carries,
rad per N m of that group's torque) and, when identified, ``rod_sag`` (mm at 1 m). The
compliance starts at 0 (the rigid robot): the problem is linear in it, so the start does not
matter.

The masses (:func:`robot_masses`, docs/models.md): a URDF's link inertials where the robot
has them, else :data:`PRESET_MASS_TABLE` (each entry citing its source), else unit lumped
groups whose coefficients are identified; the result's ``mass_source`` says which.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from multical.identify.parameters import ANGLE_SCALE_MM
from multical.kinematics.mdh import THETA, chain, jacobian_from_chain
from multical.measurement.errors import InputError
from multical.robots.model import Robot
from multical.robots.rod import Rod

if TYPE_CHECKING:
    from multical.simulate.robot import LumpedMass

Array = NDArray[np.float64]

DEFAULT_JOINTS = (2, 3)
"""The gravity-loaded joints of a 6R arm (shoulder and elbow) whose stiffness is identified."""
MIN_T = 3.0
"""A compliance or an identified sag is kept only when it is this many standard errors above
zero; otherwise it is held at zero (rigid joint, straight rod) and the solve repeated. With
the effects off the unknowns then almost always drop out, so the compliant model does not fit
noise (docs/models.md)."""
SUPPORT_RTOL = 0.02
"""A non-geometric unknown is refused when the part of its Jacobian column that the other
unknowns cannot reproduce is below this fraction of the column: its standard error is then
over 50 times what the same readings would give it alone, and the data cannot tell it from a
change of geometry or device pose. Measured on the TX90: 0.16-0.47 with 2 to 5 mounting
positions, 0.003-0.03 with one (docs/models.md)."""


def default_rod_sag_mm_at_1m() -> float:
    """The virtual robot's rod sag coefficient (:class:`RodSag` default), mm at 1 m."""
    from multical.simulate.robot import RodSag

    return RodSag().tip_sag_mm_at_1m


MASSES_URDF = "urdf"
MASSES_PRESET = "preset table"
MASSES_LUMPED = "lumped (identified)"
"""Where the compliant model's masses come from, as the result reports it (``mass_source``)."""


def _ur_masses(upper_arm_kg: float, forearm_kg: float, wrist_kg: float) -> Any:
    """A UR arm's lumped masses from its link masses: the upper arm midway between MDH frames
    1 and 2, the forearm midway between 2 and 3, the three wrist links together between 3 and
    5 (the centres of mass taken midway: the tables' centres are in ROS link frames)."""

    def masses() -> tuple[LumpedMass, ...]:
        from multical.simulate.robot import LumpedMass

        return (
            LumpedMass(upper_arm_kg, 1, 2),
            LumpedMass(forearm_kg, 2, 3),
            LumpedMass(wrist_kg, 3, 5),
        )

    return masses


def _tx90_masses() -> tuple[LumpedMass, ...]:
    from multical.simulate.robot import JointCompliance

    return JointCompliance().masses


_ROS1 = (
    "ros-industrial/universal_robot@{commit} ur_description/config/{model}/physical_parameters.yaml"
)
_UR10_ROS1 = _ROS1.format(commit="5d72bdd538e4faca1c1e8ddf837b6b35e4459aef", model="ur10")
_UR5_ROS1 = _ROS1.format(commit="9238b2c4b788c43326569a60e43282aa1b1914ad", model="ur5")
_UR_ROS2 = (
    "UniversalRobots/Universal_Robots_ROS2_Description@2221ec0f720fb1af99339eb891639b499b62f1da "
    "config/{model}/physical_parameters.yaml (BSD-3; shipped in tests/fixtures/ur_description)"
)

PRESET_MASS_TABLE: dict[str, tuple[Any, str]] = {
    # model: (masses, source). Link masses, kg: upper arm, forearm, wrist 1 + 2 + 3.
    "ur5e": (_ur_masses(8.058, 2.846, 1.37 + 1.3 + 0.365), _UR_ROS2.format(model="ur5e")),
    "ur10e": (_ur_masses(13.051, 3.989, 2.1 + 1.98 + 0.615), _UR_ROS2.format(model="ur10e")),
    "ur10_cb": (_ur_masses(12.93, 3.87, 1.96 + 1.96 + 0.202), _UR10_ROS1 + " (BSD-3)"),
    "ur5_cb": (_ur_masses(8.393, 2.275, 1.219 + 1.219 + 0.1879), _UR5_ROS1 + " (BSD-3)"),
    "staubli_tx90": (
        _tx90_masses,
        "estimate: the virtual robot's TX90 arm (multical.simulate.robot); Staubli publishes "
        "no link masses",
    ),
}
"""Lumped link masses of presets, each with its source. The KR 16, IRB 2600 and the other
presets have none: no public source gives their link masses (their compliance is lumped)."""
PRESET_MASS_TABLE["ur10"] = PRESET_MASS_TABLE["ur10_cb"]
PRESET_MASS_TABLE["ur5"] = PRESET_MASS_TABLE["ur5_cb"]


def lumped_groups(n_joints: int) -> tuple[LumpedMass, ...]:
    """Unit (1 kg) mass groups for the lumped compliance when no masses are known: the upper
    arm midway between frames 1 and 2, the forearm with the wrist midway between 2 and 4, the
    tool at the last frame. Their coefficients (rad per N m of a 1 kg group's torque) are
    identified, so each takes up its group's unknown mass."""
    from multical.simulate.robot import LumpedMass

    N = n_joints
    return (LumpedMass(1.0, 1, 2), LumpedMass(1.0, 2, min(4, N)), LumpedMass(1.0, N, N))


def masses_from_inertials(inertials: Any) -> tuple[LumpedMass, ...]:
    """One point mass per :class:`multical.robots.model.LinkInertial` (flange model frames)."""
    from multical.simulate.robot import LumpedMass

    return tuple(LumpedMass(m.mass_kg, m.frame, m.frame, m.com_mm) for m in inertials)


def robot_masses(robot: Robot) -> tuple[tuple[LumpedMass, ...], str]:
    """The masses of a robot (flange model frames) and their source: the URDF's inertials
    where it has them, else the preset table, else unit lumped groups (MASSES_LUMPED)."""
    if robot.inertials:
        return masses_from_inertials(robot.inertials), MASSES_URDF
    if robot.model in PRESET_MASS_TABLE:
        return PRESET_MASS_TABLE[robot.model][0](), MASSES_PRESET
    return lumped_groups(robot.n_joints), MASSES_LUMPED


def preset_masses(model: str) -> tuple[LumpedMass, ...]:
    """Lumped link masses of a preset in :data:`PRESET_MASS_TABLE`."""
    if model not in PRESET_MASS_TABLE:
        raise InputError(
            "model",
            f"robot {model!r} has no entry in the preset mass table "
            f"(known: {', '.join(sorted(PRESET_MASS_TABLE))}); its compliance is lumped",
        )
    return tuple(PRESET_MASS_TABLE[model][0]())


def to_tcp_frames(
    masses: tuple[LumpedMass, ...], flange_mdh: Array, tcp_mdh: Array
) -> tuple[LumpedMass, ...]:
    """The masses with each centre of mass in frame N re-expressed in the TCP model's frame N
    (the rod moves that frame; the other frames are the flange model's)."""
    from multical.simulate.robot import LumpedMass

    N = flange_mdh.shape[0]
    if not any(m.com_mm is not None and m.frame_a == N for m in masses):
        return masses
    zero = np.zeros((1, N))
    F, T = chain(flange_mdh, zero).frames[N][:, 0, :], chain(tcp_mdh, zero).frames[N][:, 0, :]
    bottom = np.array([[0.0, 0.0, 0.0, 1.0]])
    T_flange_tcp = np.linalg.solve(np.vstack([F, bottom]), np.vstack([T, bottom]))
    out = []
    for m in masses:
        if m.com_mm is not None and m.frame_a == N:
            c = np.linalg.solve(T_flange_tcp, np.append(m.com_mm, 1.0))[:3]
            m = LumpedMass(m.mass_kg, N, N, (float(c[0]), float(c[1]), float(c[2])))
        out.append(m)
    return tuple(out)


def _mass_dict(m: LumpedMass) -> dict[str, Any]:
    d: dict[str, Any] = {"mass_kg": m.mass_kg, "frame_a": m.frame_a, "frame_b": m.frame_b}
    if m.com_mm is not None:
        d["com_mm"] = list(m.com_mm)
    return d


def _mass_from_dict(d: dict[str, Any]) -> LumpedMass:
    from multical.simulate.robot import LumpedMass

    com = d.get("com_mm")
    c = None if com is None else (float(com[0]), float(com[1]), float(com[2]))
    return LumpedMass(float(d["mass_kg"]), int(d["frame_a"]), int(d["frame_b"]), c)


def _pairs(
    masses: tuple[LumpedMass, ...], joints: tuple[int, ...], lumped: bool
) -> list[tuple[int, int | None]]:
    """(joint, mass group or None) of each compliance coefficient."""
    if not lumped:
        return [(j, None) for j in joints]
    return [(j, g) for j in joints for g, m in enumerate(masses) if m.loads(j)]


def _pair_torques(
    masses: tuple[LumpedMass, ...], pairs: list[tuple[int, int | None]], mdh: Array, q: Array
) -> Array:
    """(n, len(pairs)) gravity torque of each coefficient's masses about its joint, N m."""
    from multical.simulate.robot import JointCompliance

    cols = []
    for j, g in pairs:
        unit = JointCompliance(masses if g is None else (masses[g],), (j,), (1.0,))
        cols.append(unit.torques_Nm(mdh, q)[:, 0])
    return np.array(cols).T.reshape(q.shape[0], len(pairs))


@dataclass(frozen=True)
class CompliantModel:
    """Fixed part of the compliant model (never mutated by an evaluation).

    rod : the measuring rod; masses : lumped link masses (TCP model frames); joints : 1-based
    compliant joints; rod_sag_mm_at_1m : the rod's sag coefficient (its start value when
    identified); identify_rod_sag : identify the coefficient too (else it is held);
    scale : (m,) TCP mm per unit of each unknown at its typical size (for the rank test and the
    step tolerance: ANGLE_SCALE_MM times the RMS torque for a compliance; the cube of the
    longest segment in m for the sag);
    lumped : one coefficient per joint and mass group it carries (``c{j}_m{g}``, rad per N m of
    that group's torque: the group's mass need not be known) instead of one per joint;
    mass_source : where the masses come from (MASSES_URDF, MASSES_PRESET, MASSES_LUMPED, or
    "given").
    """

    rod: Rod
    masses: tuple[LumpedMass, ...]
    joints: tuple[int, ...] = DEFAULT_JOINTS
    rod_sag_mm_at_1m: float = 0.3
    identify_rod_sag: bool = False
    scale: tuple[float, ...] = ()
    lumped: bool = False
    mass_source: str = "given"

    @property
    def pairs(self) -> list[tuple[int, int | None]]:
        return _pairs(self.masses, self.joints, self.lumped)

    @property
    def names(self) -> list[str]:
        comp = [f"c{j}" if g is None else f"c{j}_m{g + 1}" for j, g in self.pairs]
        return comp + (["rod_sag"] if self.identify_rod_sag else [])

    @property
    def n_compliances(self) -> int:
        return len(self.pairs)

    @property
    def n_params(self) -> int:
        return self.n_compliances + int(self.identify_rod_sag)

    def start(self) -> Array:
        """(m,) start values: rigid joints, the rod's sag coefficient."""
        n = self.n_compliances
        return np.array([0.0] * n + [self.rod_sag_mm_at_1m] * self.identify_rod_sag)

    def with_scale(self, tcp_mdh: Array, q_rad: Array) -> CompliantModel:
        """The model with ``scale`` set from the session's configurations q_rad (n, N)."""
        tau = self.torques_Nm(tcp_mdh, q_rad)
        s = [ANGLE_SCALE_MM * max(float(np.sqrt(np.mean(t**2))), 1e-6) for t in tau.T]
        if self.identify_rod_sag:
            s.append((max(self.rod.l1_mm, self.rod.l2_mm) / 1000.0) ** 3)
        return replace(self, scale=tuple(s))

    def torques_Nm(self, tcp_mdh: Array, q_rad: Array) -> Array:
        """(n, m_c) gravity torque of each compliance coefficient's masses about its joint,
        N m (the virtual robot's :meth:`JointCompliance.torques_Nm`)."""
        q = np.atleast_2d(np.asarray(q_rad, dtype=float))
        return _pair_torques(self.masses, self.pairs, np.asarray(tcp_mdh, dtype=float), q)

    def sag_direction_mm(self, R_base_tcp: Array) -> Array:
        """(n, 3) rod sag offset per mm at 1 m of coefficient, base frame (``RodSag``'s)."""
        from multical.simulate.robot import RodSag

        return RodSag(1.0).offset_base_mm(self.rod, R_base_tcp)

    def split(self, p: Array) -> tuple[Array, float]:
        """Compliances (m_c,) rad / N m and the sag coefficient (mm at 1 m) of p (m,)."""
        n = self.n_compliances
        c = np.asarray(p[:n], dtype=float)
        s = float(p[n]) if self.identify_rod_sag else self.rod_sag_mm_at_1m
        return c, s

    def evaluate(
        self, tcp_mdh: Array, q_rad: Array, p: Array, jacobian: bool = True
    ) -> tuple[Array, Array | None]:
        """Ball centre (n, 3) in the base frame, mm, and the Jacobian (5N + m, 3, n).

        tcp_mdh : (N, 5) TCP model; q_rad : (n, N) encoder angles; p : (m,) the unknowns.
        Jacobian rows: every MDH parameter (as :func:`jacobian_from_chain`), then the unknowns.
        """
        c, s = self.split(p)
        q = np.atleast_2d(np.asarray(q_rad, dtype=float))
        pairs = self.pairs
        idx = np.array([j - 1 for j, _ in pairs], dtype=np.int64)
        dq = np.zeros_like(q)
        tau = np.zeros((q.shape[0], len(pairs)))
        for _ in range(2):  # fixed point, as JointCompliance.deflection_rad
            tau = self.torques_Nm(tcp_mdh, q + dq)
            dq = np.zeros_like(q)
            np.add.at(dq.T, idx, (tau * c).T)
        ch = chain(tcp_mdh, q + dq)
        R = np.transpose(ch.frames[-1, :, :, :3], (1, 0, 2))  # (n, 3, 3) R_base_tcp
        u = self.sag_direction_mm(R)
        ball = ch.tcp_base + s * u
        if not jacobian:
            return ball, None
        J_mdh = jacobian_from_chain(ch)  # (5N, 3, n)
        cols = [J_mdh[5 * (j - 1) + THETA] * tau[None, :, i] for i, (j, _) in enumerate(pairs)]
        if self.identify_rod_sag:
            cols.append(u.T)
        if not cols:
            return ball, J_mdh
        return ball, np.concatenate([J_mdh, np.array(cols)], axis=0)

    def insignificant(self, p: Array, std: Array) -> list[str]:
        """Names of the unknowns the data do not show: ``p / std < MIN_T`` (one-sided: a
        compliance or a sag is positive). p, std : (m,) values and standard errors."""
        t = np.divide(p, std, out=np.zeros_like(p), where=std > 0)
        return [n for n, ti in zip(self.names, t, strict=True) if not ti >= MIN_T]

    def holding(self, held: list[str]) -> CompliantModel:
        """The model with the ``held`` unknowns fixed at their start: rigid joint, no sag. A
        lumped group cannot be held alone, so a joint with any held group is held whole."""
        joints = tuple(
            j for j in self.joints
            if not any(n == f"c{j}" or n.startswith(f"c{j}_") for n in held)
        )  # fmt: skip
        ident_sag = self.identify_rod_sag and "rod_sag" not in held
        sag = 0.0 if self.identify_rod_sag and not ident_sag else self.rod_sag_mm_at_1m
        out = replace(self, joints=joints, rod_sag_mm_at_1m=sag, identify_rod_sag=ident_sag)
        kept = set(out.names)
        scale = [s for n, s in zip(self.names, self.scale, strict=True) if n in kept]
        return replace(out, scale=tuple(scale))

    def to_dict(self, p: Array, std: Array) -> dict[str, Any]:
        """The ``compliance`` block of ``multical.result/1`` (N m/rad, mm; null = not known)."""
        c, s = self.split(p)
        sd = np.asarray(std, dtype=float)
        n = self.n_compliances

        def num(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        k = np.divide(1.0, c, out=np.full_like(c, np.inf), where=c > 0)
        return {
            "model": "compliant",
            "mass_source": self.mass_source,
            "lumped": self.lumped,
            "joints": list(self.joints),
            "coefficient_names": self.names[:n],
            "compliance_rad_per_Nm": [float(v) for v in c],
            "compliance_std_rad_per_Nm": [num(v) for v in sd[:n]],
            "stiffness_Nm_per_rad": [num(v) for v in k],
            "masses": [_mass_dict(m) for m in self.masses],
            "rod_sag": {
                "tip_sag_mm_at_1m": s,
                "identified": self.identify_rod_sag,
                "std_mm_at_1m": num(float(sd[-1])) if self.identify_rod_sag else None,
            },
        }


def from_dict(block: dict[str, Any], rod: Rod) -> tuple[CompliantModel, Array]:
    """A model and its unknowns p (m,) from a result file's ``compliance`` block."""
    try:
        masses = tuple(_mass_from_dict(m) for m in block["masses"])
        joints = tuple(int(j) for j in block["joints"])
        c = [float(v) for v in block["compliance_rad_per_Nm"]]
        sag = block["rod_sag"]
        s, ident = float(sag["tip_sag_mm_at_1m"]), bool(sag["identified"])
        lumped = bool(block.get("lumped", False))
        source = str(block.get("mass_source", "given"))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError("compliance", f"is malformed ({exc!r}); re-run the calibration") from None
    model = CompliantModel(rod, masses, joints, s, ident, lumped=lumped, mass_source=source)
    if len(c) != model.n_compliances:
        raise InputError(
            "compliance.compliance_rad_per_Nm",
            f"has {len(c)} values; the model has {model.n_compliances}; re-run the calibration",
        )
    return model, np.array(c + [s] * ident)


def compliant_for_robot(
    robot: Robot,
    rod: Rod,
    masses: Any = None,
    rod_sag_mm_at_1m: float = 0.3,
    identify_rod_sag: bool = False,
) -> CompliantModel:
    """The device-session compliant model of a robot (unscaled: see ``with_scale``): the
    ``masses`` given (TCP model frames), else :func:`robot_masses` (URDF, preset table, or
    lumped groups with identified coefficients), moved into the TCP model's frames."""
    if masses is not None:
        lumped, source = tuple(masses), "given"
    else:
        lumped, source = robot_masses(robot)
        lumped = to_tcp_frames(lumped, robot.mdh, rod.tcp_mdh(robot.mdh))
    return CompliantModel(
        rod, lumped, rod_sag_mm_at_1m=rod_sag_mm_at_1m, identify_rod_sag=identify_rod_sag,
        lumped=source == MASSES_LUMPED, mass_source=source,
    )  # fmt: skip


def standard_errors(J: Array, r: Array, cols: NDArray[np.int64], absolute: bool) -> Array:
    """(len(cols),) one-sigma standard errors of the unknowns ``cols`` of a least-squares
    solution: J (3n, p) Jacobian and r (3n,) residual (whitened when ``absolute``, then the
    covariance is ``(J^T J)^-1``; else scaled by ``RSS / (3n - p)``)."""
    cov = np.linalg.pinv(J.T @ J)
    if not absolute:
        cov = cov * float(r @ r) / max(J.shape[0] - J.shape[1], 1)
    return np.sqrt(np.clip(np.diag(cov)[cols], 0.0, None))


def support_problems(J_scaled: Array, names: list[str], extra: list[str]) -> list[str]:
    """Why the data cannot support the non-geometric unknowns ``extra`` (empty if they can).

    J_scaled : (3n, p) the identification Jacobian with columns scaled to TCP mm per mm
    (``J / scale``); names : its p unknowns. For each extra unknown, the fraction of its column
    outside the span of all the other columns; below SUPPORT_RTOL the data cannot separate it,
    and the message names the unknowns it is confused with.
    """
    out = []
    for name in extra:
        j = names.index(name)
        col = J_scaled[:, j]
        others = np.delete(J_scaled, j, axis=1)
        coef, *_ = np.linalg.lstsq(others, col, rcond=None)
        free = float(np.linalg.norm(col - others @ coef) / max(float(np.linalg.norm(col)), 1e-300))
        if free < SUPPORT_RTOL:
            other_names = [n for n in names if n != name]
            contrib = np.abs(coef) * np.linalg.norm(others, axis=0)
            top = [other_names[i] for i in np.argsort(contrib)[::-1][:3]]
            out.append(
                f"{name} cannot be separated from {', '.join(top)} by these configurations "
                f"(only {free:.1e} of its effect is independent; need >= {SUPPORT_RTOL:g})"
            )
    return out


# --- tracker sessions ---------------------------------------------------------------------


HARMONIC_PRIOR_RESIDUAL_MM = 0.1
"""With a prior on the harmonic coefficients, the readings' residual is taken to have this
standard deviation (mm; the UR arms' repeatability) when the prior is weighed against it: a
coefficient of one prior sigma costs as much as a position coordinate this far off."""


@dataclass(frozen=True)
class TrackerCompliance:
    """Joint-angle terms for tracker identification: gravity deflection and periodic joint
    errors. Joint j sits at ``q_j + sum_g c_{j,g} tau_{j,g}(q) + sum_k (a_{j,k} sin(k q_j) +
    b_{j,k} cos(k q_j))``, with ``tau_{j,g}`` the gravity torque of mass group g about joint j
    (N m, at the nominal model: the deflection changes it by ~1e-4 of itself) and the
    harmonics a joint-angle error periodic in that joint's own commanded angle (k cycles per
    revolution: a strain-wave gear's transmission error, an encoder's eccentricity or its
    scale's interpolation error). Both enter exactly like a theta offset times a known
    function of q, so their Jacobian columns are the joint's column times that function.

    masses : lumped link masses (frames of the flange model); joints : 1-based compliant
    joints; lumped : one coefficient per joint and mass group it carries (``c{j}_m{g}``, rad
    per N m of that group's torque: the group's mass need not be known) instead of one per
    joint (``c{j}``, rad per N m, the masses as given); harmonics : (joint 1-based, k cycles
    per revolution) pairs, two coefficients each (``h{j}_s{k}``, ``h{j}_c{k}``, rad);
    harmonic_prior_rad : None (the harmonics are plain unknowns, dropped like the
    compliances when the data cannot tell them apart) or the standard deviation (rad) of a
    zero-mean Gaussian prior on each harmonic coefficient (a ridge: the data need not fix
    them all; :data:`HARMONIC_PRIOR_RESIDUAL_MM` weighs it against the readings).
    """

    masses: tuple[LumpedMass, ...]
    joints: tuple[int, ...] = (2, 3, 4)
    lumped: bool = False
    mass_source: str = "given"
    harmonics: tuple[tuple[int, int], ...] = ()
    harmonic_prior_rad: float | None = None

    def _pairs(self) -> list[tuple[int, int | None]]:
        return _pairs(self.masses, self.joints, self.lumped)

    @property
    def names(self) -> list[str]:
        comp = [f"c{j}" if g is None else f"c{j}_m{g + 1}" for j, g in self._pairs()]
        return comp + [f"h{j}_{f}{k}" for j, k in self.harmonics for f in ("s", "c")]

    @property
    def n_params(self) -> int:
        return len(self._pairs()) + 2 * len(self.harmonics)

    @property
    def prior_mask(self) -> NDArray[np.bool_]:
        """(n_params,) True for the coefficients under the harmonic prior."""
        mask = np.zeros(self.n_params, dtype=bool)
        if self.harmonic_prior_rad is not None:
            mask[len(self._pairs()) :] = True
        return mask

    def without_harmonics(self) -> TrackerCompliance:
        return replace(self, harmonics=())

    def holding(self, held: list[str]) -> TrackerCompliance:
        """The model without the coefficients ``held`` (rigid for them): a joint whose
        coefficients are all held is dropped; a lumped group cannot be dropped alone, so a
        joint with any held group is dropped whole; a harmonic with either coefficient held
        is dropped."""
        joints = tuple(
            j for j in self.joints
            if not any(n == f"c{j}" or n.startswith(f"c{j}_") for n in held)
        )  # fmt: skip
        harmonics = tuple(
            (j, k) for j, k in self.harmonics
            if f"h{j}_s{k}" not in held and f"h{j}_c{k}" not in held
        )  # fmt: skip
        return replace(self, joints=joints, harmonics=harmonics)

    def columns(self, mdh: Array, q_rad: Array) -> tuple[Array, NDArray[np.int64]]:
        """The function of q each coefficient multiplies (n, m): gravity torques (N m) at
        joints q_rad (n, N) of the flange table mdh (N, 5), then sin and cos of each harmonic
        (1); and the 0-based joint (m,) each coefficient turns."""
        q = np.atleast_2d(np.asarray(q_rad, dtype=float))
        pairs = self._pairs()
        tau = _pair_torques(self.masses, pairs, np.asarray(mdh, dtype=float), q)
        joint = [j - 1 for j, _ in pairs]
        if self.harmonics:
            hj = np.array([j - 1 for j, _ in self.harmonics], dtype=np.int64)
            hk = np.array([k for _, k in self.harmonics], dtype=float)
            arg = q[:, hj] * hk  # (n, h) rad
            sc = np.stack([np.sin(arg), np.cos(arg)], axis=2).reshape(len(q), -1)
            tau = np.hstack([tau, sc])
            joint += np.repeat(hj, 2).tolist()
        return tau, np.array(joint, dtype=np.int64)

    def deflection_rad(self, mdh: Array, q_rad: Array, c: Array) -> Array:
        """(n, N) joint deflection of coefficients c (m,) at joints q_rad (n, N), rad."""
        q = np.atleast_2d(np.asarray(q_rad, dtype=float))
        tau, joint = self.columns(mdh, q)
        dq = np.zeros_like(q)
        np.add.at(dq.T, joint, (tau * np.asarray(c, dtype=float)).T)
        return dq

    def to_dict(self, c: Array, std: Array) -> dict[str, Any]:
        """The ``compliance`` block of a tracker result (compliances rad per N m, harmonic
        coefficients rad; null = not known)."""

        def entry(n: str, v: float, s: float) -> dict[str, Any]:
            unit = "rad" if n.startswith("h") else "rad_per_Nm"
            return {
                "name": n,
                unit: float(v),
                f"std_{unit}": float(s) if np.isfinite(s) else None,
            }

        return {
            "model": "lumped" if self.lumped else "preset",
            "mass_source": self.mass_source,
            "joints": list(self.joints),
            "masses": [_mass_dict(m) for m in self.masses],
            "harmonics": [{"joint": j, "cycles_per_rev": k} for j, k in self.harmonics],
            "harmonic_prior_rad": self.harmonic_prior_rad,
            "coefficients": [entry(n, v, s) for n, v, s in zip(self.names, c, std, strict=True)],
        }


def tracker_compliance_from_dict(block: Any, where: str) -> tuple[TrackerCompliance, Array]:
    """A tracker result's ``compliance`` block back as the model and its coefficients."""
    try:
        masses = tuple(_mass_from_dict(m) for m in block["masses"])
        prior = block.get("harmonic_prior_rad")
        model = TrackerCompliance(
            masses,
            tuple(int(j) for j in block["joints"]),
            block["model"] == "lumped",
            str(block.get("mass_source", "given")),
            tuple((int(h["joint"]), int(h["cycles_per_rev"])) for h in block.get("harmonics", [])),
            None if prior is None else float(prior),
        )
        c = np.array(
            [float(e["rad"] if "rad" in e else e["rad_per_Nm"]) for e in block["coefficients"]],
            dtype=float,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{where}.compliance", f"is malformed ({exc!r})") from None
    if len(c) != model.n_params:
        raise InputError(
            f"{where}.compliance.coefficients",
            f"has {len(c)} values; the model has {model.n_params} ({', '.join(model.names)})",
        )
    return model, c


def joint_harmonics(
    robot: Robot | str,
    joints: tuple[int, ...],
    cycles_per_rev: tuple[int, ...],
    prior_rad: float | None = None,
    base: TrackerCompliance | None = None,
) -> TrackerCompliance:
    """Periodic joint errors: harmonics k in ``cycles_per_rev`` of each joint in ``joints``
    (1-based), with a prior of ``prior_rad`` (None: none), added to the compliance ``base``
    (None: the geometric model with the harmonics alone)."""
    if prior_rad is not None and not (math.isfinite(prior_rad) and prior_rad > 0):
        raise InputError("harmonic_prior_rad", f"is {prior_rad}; expected a positive angle")
    if any(int(k) != k or k < 1 for k in cycles_per_rev):
        raise InputError("harmonics", "cycles per revolution must be integers >= 1")
    pairs = tuple((int(j), int(k)) for j in joints for k in cycles_per_rev)
    if base is None:
        base = replace(tracker_compliance(robot, "preset"), joints=())
    return replace(base, harmonics=base.harmonics + pairs, harmonic_prior_rad=prior_rad)


def tracker_compliance(
    robot: Robot | str, kind: str, joints: tuple[int, ...] = (2, 3, 4)
) -> TrackerCompliance:
    """The tracker compliance of a robot (or a preset model name): ``kind`` 'preset' (one
    coefficient per joint, the masses of :func:`robot_masses`: the URDF's inertials or the
    preset table) or 'lumped' (one per joint and mass group). A robot with no known masses
    gets the lumped coefficients of unit groups whatever the kind (``mass_source`` says so)."""
    if kind not in ("preset", "lumped"):
        raise InputError("compliance", f"is {kind!r}; expected 'preset' or 'lumped'")
    if isinstance(robot, str):
        if robot not in PRESET_MASS_TABLE:
            from multical.robots.presets import preset

            try:
                robot = preset(robot)
            except KeyError as exc:
                raise InputError("robot", str(exc.args[0])) from None
            masses, source = robot_masses(robot)
        else:
            masses, source = tuple(PRESET_MASS_TABLE[robot][0]()), MASSES_PRESET
    else:
        masses, source = robot_masses(robot)
    lumped = kind == "lumped" or source == MASSES_LUMPED
    return TrackerCompliance(masses, joints, lumped, source)
