"""Simulation studies: the five methods on the same virtual robots (paper Fig. S3, Tables 3-4).

One *trial* is one virtual robot (seeded by ``(seed, trial)``) measured by one method at one
setting, identified, and scored the paper's way (Section 5): 100 whole-workspace configurations
measured with 43 um noise, rigidly registered, mean / max / median / std of the distance
errors. Every method and setting of a trial sees the same robot and validation set (a paired
comparison), and every random stream is derived from ``(seed, trial, setting)``, so the same
seed gives identical tables whatever the process pool does.

Realism profiles:

- ``ideal``: rigid robot, and each method's own noise only (MultiCal: sensor sigma1, joint
  sigma2, no mounting or table error, open-loop readings) -- the paper's theoretical
  comparison;
- ``paper``: joint compliance and rod sag on the robot (sag switchable), MultiCal with the
  paper's device (3 um sensors, 17.2 um mean mounting error, 20 um table, closed-loop
  alignment) and encoder noise sigma2 -- the paper's experiments.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from multical.identify.calibrate import calibrate
from multical.kinematics.mdh import fk_tcp
from multical.robots.presets import staubli_tx90
from multical.robots.rod import Rod
from multical.simulate.alignment import Alignment
from multical.simulate.cpa import identify_cpa
from multical.simulate.methods import (
    METHODS,
    MethodNoise,
    identify_1dm,
    identify_3dm,
    identify_6dm,
)
from multical.simulate.robot import JointCompliance, RodSag, VirtualRobot
from multical.simulate.selection import multical_plan
from multical.simulate.session import (
    PAPER_FIXTURE_W_MM,
    PAPER_MOUNTING_MEAN_MM,
    PAPER_TABLE_RMS_MM,
    SimulationNoise,
    default_T_base_W,
    per_axis_sd_from_mean_3d,
    random_errors,
    simulate_session,
    workspace_configurations,
)
from multical.validation import registered_errors

Array = NDArray[np.float64]

VALIDATION_COUNT = 100
VALIDATION_NOISE_MM = 0.043
ONE_DM_CONFIGURATION_FACTOR = 3
"""1DM measures one length per configuration, the others three coordinates: it gets three
times the configurations, so every method has the same number of scalar measurements."""
POSITION_SUBSETS = {1: (0,), 2: (0, 4), 3: (0, 1, 3), 4: (0, 1, 3, 4), 5: (0, 1, 2, 3, 4)}
"""Fixture positions (0-based into Table 1) used with p positions: spread over the fixture."""

PAPER_RODS: tuple[tuple[float, float, float], ...] = (
    (125, 200, 90),
    (125, 350, 90),
    (125, 500, 90),
    (275, 425, 90),
    (425, 650, 90),
    (100, 100, 135),
    (150, 150, 135),
    (200, 200, 135),
    (250, 300, 135),
    (350, 450, 135),
)
"""The ten rods of Table 3 (l1_mm, l2_mm, gamma_deg)."""


@dataclass(frozen=True)
class TrialSpec:
    """One identification of one virtual robot.

    study / setting : labels of the table row; method : one of ``METHODS``;
    rod : (l1_mm, l2_mm, gamma_deg); n_configurations : configurations (MultiCal: total over
    the positions; 1DM: times ``ONE_DM_CONFIGURATION_FACTOR``; CPA: ``n // 6`` per joint);
    one_dm_factor : 1DM's configurations per configuration of the others;
    sigma1_mm / sigma2_deg : measurement and joint noise; realism : ``ideal`` or ``paper``;
    rod_sag / compliance : rod sag and joint compliance on (``paper`` only);
    selection : MultiCal's configurations ``random`` or ``d-optimal`` (greedy from a pool of 40
    per position, :mod:`multical.simulate.selection`, until the planning issue's DETMAX);
    positions : fixture positions (MultiCal);
    validation_noise_mm : the validation scanner's noise per axis (``None``: 43 um with the
    ``paper`` realism, 0 with ``ideal``, where it would swamp the differences between methods);
    seed / trial : the robot is seeded by (seed, trial); stream : this setting's own stream.
    """

    study: str
    setting: str
    method: str
    rod: tuple[float, float, float] = (125.0, 500.0, 90.0)
    n_configurations: int = 30
    sigma1_mm: float = 0.01
    sigma2_deg: float = 0.0
    realism: str = "ideal"
    rod_sag: bool = True
    compliance: bool = True
    positions: int = 5
    selection: str = "random"
    one_dm_factor: int = ONE_DM_CONFIGURATION_FACTOR
    validation_noise_mm: float | None = None
    seed: int = 0
    trial: int = 0
    stream: int = 0


def _virtual_robot(spec: TrialSpec) -> VirtualRobot:
    """The trial's robot: the same geometry for every method, setting and rod of a trial."""
    robot = staubli_tx90()
    rod = Rod(*spec.rod)
    errors = random_errors(robot, rod, np.random.default_rng([spec.seed, spec.trial, 0]))
    if spec.realism == "ideal":
        return VirtualRobot(robot, rod, errors)
    if spec.realism == "paper":
        return VirtualRobot(
            robot,
            rod,
            errors,
            JointCompliance() if spec.compliance else None,
            RodSag() if spec.rod_sag else None,
        )
    raise ValueError(f"realism is {spec.realism!r}; expected 'ideal' or 'paper'")


def _multical(spec: TrialSpec, virtual: VirtualRobot, rng: np.random.Generator) -> Array:
    sigma2 = float(np.deg2rad(spec.sigma2_deg))
    subset = POSITION_SUBSETS[spec.positions]
    per_position = max(1, round(spec.n_configurations / len(subset)))
    if spec.realism == "paper":
        noise = SimulationNoise(
            sensor_mm=spec.sigma1_mm,
            encoder_rad=sigma2,
            datum_mm=per_axis_sd_from_mean_3d(PAPER_MOUNTING_MEAN_MM),
            fixture_table_mm=PAPER_TABLE_RMS_MM / np.sqrt(3.0),
        )
        alignment: Alignment | None = Alignment()
    else:
        noise, alignment = SimulationNoise(spec.sigma1_mm, sigma2, 0.0), None
    fixture = PAPER_FIXTURE_W_MM[list(subset)]
    q_plan, pos_plan = None, None
    if spec.selection == "d-optimal":
        q_plan, pos_plan = multical_plan(
            virtual.robot,
            virtual.nominal_tcp_mdh,
            fixture,
            default_T_base_W(),
            per_position * len(subset),
            rng,
        )
    session, _ = simulate_session(
        virtual=virtual,
        per_position=per_position,
        fixture_W_mm=fixture,
        noise=noise,
        seed=rng,
        configurations_rad=q_plan,
        position_index=pos_plan,
        alignment=alignment,
    )
    return calibrate(session).tcp_mdh


def run_trial(spec: TrialSpec) -> dict[str, Any]:
    """Identify and validate one trial; a row for the CSV (errors in mm)."""
    virtual = _virtual_robot(spec)
    rng = np.random.default_rng([spec.seed, spec.trial, 1, spec.stream])
    noise = MethodNoise(spec.sigma1_mm, float(np.deg2rad(spec.sigma2_deg)))
    n = spec.n_configurations
    if spec.method == "multical":
        tcp = _multical(spec, virtual, rng)
    elif spec.method == "3dm":
        tcp = identify_3dm(virtual, n, noise, rng).tcp_mdh
    elif spec.method == "6dm":
        tcp = identify_6dm(virtual, n, noise, rng).tcp_mdh
    elif spec.method == "1dm":
        tcp = identify_1dm(virtual, spec.one_dm_factor * n, noise, rng).tcp_mdh
    elif spec.method == "cpa":
        tcp = identify_cpa(virtual, max(3, n // 6), noise, rng).tcp_mdh
    else:
        raise ValueError(f"method is {spec.method!r}; expected one of {', '.join(METHODS)}")
    vrng = np.random.default_rng([spec.seed, spec.trial, 2])
    q = workspace_configurations(virtual.robot, VALIDATION_COUNT, vrng, virtual.tcp_mdh)
    sd = spec.validation_noise_mm
    if sd is None:
        sd = VALIDATION_NOISE_MM if spec.realism == "paper" else 0.0
    measured = virtual.ball_base_mm(q) + vrng.normal(0, sd, (len(q), 3))
    d = registered_errors(fk_tcp(tcp, q), measured)
    row: dict[str, Any] = asdict(spec)
    row["rod"] = "-".join(f"{v:g}" for v in spec.rod)
    row.update(
        mean_mm=float(d.mean()),
        max_mm=float(d.max()),
        median_mm=float(np.median(d)),
        std_mm=float(d.std()),
    )
    return row


def run_trials(
    specs: Sequence[TrialSpec],
    workers: int = 1,
    progress: Callable[[int], None] | None = None,
) -> list[dict[str, Any]]:
    """Run the trials (in a process pool when ``workers > 1``); rows in the order of specs.

    progress : called with the number of trials just finished.
    """
    if workers <= 1:
        rows = []
        for s in specs:
            rows.append(run_trial(s))
            if progress:
                progress(1)
        return rows
    with ProcessPoolExecutor(max_workers=workers) as pool:
        rows = []
        for row in pool.map(run_trial, specs, chunksize=max(1, len(specs) // (8 * workers))):
            rows.append(row)
            if progress:
                progress(1)
        return rows


# --- the studies ------------------------------------------------------------------------------

SIGMA1_LEVELS_MM = (0.005, 0.01, 0.02, 0.05)
SIGMA2_LEVELS_DEG = (0.0005, 0.001, 0.002, 0.005)
CONFIGURATION_COUNTS = (20, 30, 40)
TABLE4_NOISE_MM = {"3dm": 0.043 / np.sqrt(3.0), "6dm": 0.2 / 3.0, "multical": 0.003}
"""Table 4's devices: laser scanner 43 um (3D, per axis /sqrt 3), binocular vision
3 sigma = 0.2 mm, MultiCal's 3 um sensors (plus its mounting and table errors)."""


def _stream(spec: TrialSpec) -> int:
    """A stable id of the setting (everything but seed, trial, stream): the same setting draws
    the same numbers whatever else a study runs beside it."""
    key = replace(spec, seed=0, trial=0, stream=0)
    return zlib.crc32(repr(key).encode())


def _expand(base: Iterable[TrialSpec], trials: int, seed: int) -> list[TrialSpec]:
    out = []
    for spec in base:
        stream = _stream(spec)
        for t in range(trials):
            out.append(replace(spec, seed=seed, trial=t, stream=stream))
    return out


def compare_specs(
    trials: int,
    seed: int,
    sigma1_levels_mm: Sequence[float] = SIGMA1_LEVELS_MM,
    sigma2_levels_deg: Sequence[float] = SIGMA2_LEVELS_DEG,
    counts: Sequence[int] = CONFIGURATION_COUNTS,
    methods: Sequence[str] = METHODS,
    one_dm_factor: int = ONE_DM_CONFIGURATION_FACTOR,
) -> list[TrialSpec]:
    """Fig. S3 on the ideal robot (every method against sigma1 at sigma2 = 0, against sigma2 at
    sigma1 = 0, both with 30 configurations, and against the number of configurations at
    sigma1 = 0.01 mm, sigma2 = 0.001 deg) and Table 4 (3DM, 6DM, MultiCal with the paper's
    devices on the realistic robot, 20/30/40 configurations)."""

    def factor(m: str) -> int:  # only 1DM's specs carry it, so the others keep their streams
        return one_dm_factor if m == "1dm" else ONE_DM_CONFIGURATION_FACTOR

    base = []
    for s1 in sigma1_levels_mm:
        base += [
            TrialSpec("sigma1", f"{s1:g}", m, sigma1_mm=s1, one_dm_factor=factor(m))
            for m in methods
        ]
    for s2 in sigma2_levels_deg:
        base += [
            TrialSpec("sigma2", f"{s2:g}", m, sigma1_mm=0.0, sigma2_deg=s2, one_dm_factor=factor(m))
            for m in methods
        ]
    for n in counts:
        base += [
            TrialSpec(
                "configurations",
                str(n),
                m,
                n_configurations=n,
                sigma1_mm=0.01,
                sigma2_deg=0.001,
                one_dm_factor=factor(m),
            )
            for m in methods
        ]
    for n in counts:
        base += [
            TrialSpec(
                "table4",
                str(n),
                m,
                n_configurations=n,
                sigma1_mm=TABLE4_NOISE_MM[m],
                sigma2_deg=0.0005,
                realism="paper",
            )
            for m in ("3dm", "6dm", "multical")
            if m in methods
        ]
    return _expand(base, trials, seed)


ROD_SETTINGS = ("rigid, sensor only", "device, sag off", "device, sag on")
"""The rods study's profiles: the paper's simulation (rigid rod and robot, 3 um sensors), then
the paper's device (mounting and table errors, alignment, encoder noise) without and with rod
sag. Compliance is off (it would add the same ~0.15 mm floor to every rod; see Table 4)."""


def _device_spec(study: str, setting: str, **kw: Any) -> TrialSpec:
    """MultiCal with the paper's device on a rigid robot, scored against the true ball."""
    fields: dict[str, Any] = dict(
        sigma1_mm=0.003,
        sigma2_deg=0.0005,
        realism="paper",
        compliance=False,
        rod_sag=False,
        validation_noise_mm=0.0,
    )
    fields.update(kw)
    return TrialSpec(study, setting, "multical", **fields)


def rods_specs(
    trials: int,
    seed: int,
    rods: Sequence[tuple[float, float, float]] = PAPER_RODS,
    n_configurations: int = 30,
    selection: str = "random",
) -> list[TrialSpec]:
    """Table 3: MultiCal with each rod in the three ``ROD_SETTINGS`` (validated against the
    true ball: the 43 um scanner would add a floor that hides differences of ~10 um)."""
    base = []
    for rod in rods:
        r = (float(rod[0]), float(rod[1]), float(rod[2]))
        common: dict[str, Any] = dict(rod=r, n_configurations=n_configurations, selection=selection)
        base.append(
            _device_spec("rods", ROD_SETTINGS[0], realism="ideal", sigma2_deg=0.0, **common)
        )
        base.append(_device_spec("rods", ROD_SETTINGS[1], **common))
        base.append(_device_spec("rods", ROD_SETTINGS[2], rod_sag=True, **common))
    return _expand(base, trials, seed)


def positions_specs(
    trials: int, seed: int, n_configurations: int = 30, selection: str = "random"
) -> list[TrialSpec]:
    """MultiCal with 1-5 fixture positions and the same total configurations: with the sensor
    alone (``positions-ideal``) and with the paper's device errors (``positions``)."""
    base = []
    for study, extra in (
        ("positions-ideal", {"realism": "ideal", "sigma2_deg": 0.0}),
        ("positions", {}),
    ):
        base += [
            _device_spec(
                study,
                str(p),
                positions=p,
                n_configurations=n_configurations,
                selection=selection,
                **extra,
            )
            for p in (1, 2, 3, 4, 5)
        ]
    return _expand(base, trials, seed)


def summarise(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean over trials of each statistic, per (study, setting, method, rod), in first-seen
    order; ``sem_mm`` is the standard error of ``mean_mm`` over the trials; ``vs_multical`` is
    the mean error over MultiCal's at the same setting, ``trials`` the count."""
    groups: dict[tuple[str, str, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["study"], r["setting"], r["method"], r["rod"]), []).append(r)
    out = []
    for (study, setting, method, rod), rs in groups.items():
        s: dict[str, Any] = {
            "study": study,
            "setting": setting,
            "method": method,
            "rod": rod,
            "trials": len(rs),
        }
        for key in ("mean_mm", "max_mm", "median_mm", "std_mm"):
            s[key] = float(np.mean([r[key] for r in rs]))
        means = np.array([r["mean_mm"] for r in rs])
        s["sem_mm"] = float(means.std(ddof=1) / np.sqrt(len(means))) if len(means) > 1 else 0.0
        out.append(s)
    ref = {
        (s["study"], s["setting"], s["rod"]): s["mean_mm"] for s in out if s["method"] == "multical"
    }
    for s in out:
        m = ref.get((s["study"], s["setting"], s["rod"]))
        s["vs_multical"] = float(s["mean_mm"] / m) if m else float("nan")
    return out
