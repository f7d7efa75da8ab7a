"""The importers on the real files (docs/realdata.md): column order, units and frames.

The data sets are never copied into the repository: they are read from ``$MULTICAL_REALDATA``
or ``../shared/realdata`` from the repository root, and these tests skip, saying where they
looked, when the folder is absent.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from multical.cli.main import main
from multical.identify.tracker import calibrate_tracker, target_in_base_mm
from multical.io.realdata import (
    ImportError_,
    import_dataset,
    ipa_ur10_landgraf2021,
    pauljac_ur5_jacobi2025,
    realdata_root,
)
from multical.kinematics.transforms import rot_z
from multical.measurement.session import load_measurements
from multical.measurement.tracker import TrackerSession

ROOT = realdata_root(Path(__file__).resolve().parents[2])
UR5 = ROOT / "pauljac_ur5_jacobi2025"
UR10 = ROOT / "ipa_ur10_landgraf2021"
needs_ur5 = pytest.mark.skipif(
    not UR5.is_dir(), reason=f"the UR5 data set is not at {UR5} (set $MULTICAL_REALDATA)"
)
needs_ur10 = pytest.mark.skipif(
    not UR10.is_dir(), reason=f"the UR10 data set is not at {UR10} (set $MULTICAL_REALDATA)"
)


@needs_ur5
def test_ur5_columns_units_and_the_measured_point():
    grid = pauljac_ur5_jacobi2025(UR5, "grid")
    test = pauljac_ur5_jacobi2025(UR5, "random")
    assert (grid.n_readings, test.n_readings) == (1000, 20)
    assert grid.sigma_I_mm is None
    # first grid row: joints in degrees, actual = target - dif, mm
    assert grid.joints_rad[0, 0] == pytest.approx(np.deg2rad(-22.933297010882566))
    assert grid.joints_rad[0, 5] == pytest.approx(np.deg2rad(-5.552224723991238))
    assert grid.points_I_mm[0] == pytest.approx(
        [-430.32784075885013 + 2.144122241149887, -6.2740647628546 + 3.5212622371454003,
         -98.6368469428076 - 0.8144149428075877]
    )  # fmt: skip


@needs_ur5
def test_ur5_nominal_model_reproduces_the_sources_targets():
    """The DH -> MDH conversion, joint order and signs: the stored targets are the nominal FK
    of the SMR at (0, 0.07, 31) mm in the flange with an identity base (the README's check)."""
    grid = pauljac_ur5_jacobi2025(UR5, "grid")
    with (UR5 / "data" / "3D_UR5_uncalibrated_grid_cleaned.csv").open() as f:
        rows = list(csv.DictReader(f))
    targets = np.array([[float(r[c]) for c in ("x_t", "y_t", "z_t")] for r in rows])
    robot = grid.robot
    T = robot.fk_flange(grid.joints_rad)
    smr = T[:, :3, :3] @ np.array([0.0, 0.07, 31.0]) + T[:, :3, 3]
    assert np.linalg.norm(smr - targets, axis=1).mean() < 0.05


@needs_ur5
def test_ur5_frame_fit_puts_the_nominal_fk_near_the_measured_points():
    grid = pauljac_ur5_jacobi2025(UR5, "grid")
    res = calibrate_tracker(grid, parameters=[])  # the frame and the target only
    d = np.linalg.norm(res.residual_I_mm, axis=1)
    # the README: 0.63 mm mean (max 2.3) after such a fit; before it, |dif| is 2.6 mm
    assert d[0] < 2.5 and d.mean() < 0.7
    assert res.target_frameN_mm[2] == pytest.approx(31.0, abs=5.0)


@needs_ur10
def test_ur10_decimal_commas_units_and_sigmas():
    c = ipa_ur10_landgraf2021(UR10, "C")
    assert c.n_readings == 2773
    assert c.joints_rad[0] == pytest.approx([-3.14159, -1.5708, 0.0, -1.5708, 0.0, 0.0])
    assert c.points_I_mm[0] == pytest.approx([383.97123, -3240.7562, 201.72621])
    assert c.sigma_I_mm is not None
    assert c.sigma_I_mm[0] == pytest.approx([0.041565, 0.022023, 0.0055848])
    assert 0.005 < float(np.median(c.sigma_I_mm[:, 0])) < 0.02  # the README: about 0.01 mm
    # the probe's planned origin: 109 mm out along the flange's z axis
    assert c.target_frameN_mm == pytest.approx([0.0, 0.0, 109.0], abs=0.2)
    a = ipa_ur10_landgraf2021(UR10, "A")
    assert a.sigma_I_mm is None and a.n_readings == 11911


@needs_ur10
def test_ur10_nominal_model_reproduces_the_commanded_goals():
    """Goal = Rz(180 deg) FK_DH(q) Trans(0, 0, 109 mm) in base_link, m (the README)."""
    c = ipa_ur10_landgraf2021(UR10, "C")
    path = UR10 / "data" / "Series_C" / "measurements_random_poses.csv"
    with path.open() as f:
        rows = list(csv.DictReader(f, delimiter=";"))
    goal = 1000 * np.array([[float(r[f"Goal {a}"].replace(",", ".")) for a in "xyz"] for r in rows])
    T = c.robot.fk_flange(c.joints_rad)
    tcp = T[:, :3, :3] @ np.array([0.0, 0.0, 109.0]) + T[:, :3, 3]
    assert np.linalg.norm(tcp @ rot_z(np.pi).T - goal, axis=1).mean() < 0.2


@needs_ur10
def test_ur10_frame_fit_puts_the_nominal_fk_near_the_measured_points():
    c = ipa_ur10_landgraf2021(UR10, "C").subset(np.arange(300))
    res = calibrate_tracker(c, parameters=[])
    d = np.linalg.norm(res.residual_I_mm, axis=1)
    assert d.mean() < 8.0  # the README: 5.2 mm mean after a rigid fit of the whole series
    calibrated = calibrate_tracker(c)
    assert np.linalg.norm(calibrated.residual_I_mm, axis=1).mean() < 0.6
    # the model in the tracker frame, used directly
    f = target_in_base_mm(calibrated.robot.mdh, calibrated.target_frameN_mm, c.joints_rad[:3])
    T = np.linalg.inv(calibrated.T_base_I)
    assert np.allclose(calibrated.predict_I_mm(c.joints_rad[:3]), f @ T[:3, :3].T + T[:3, 3])


@needs_ur5
def test_multical_import_writes_a_session_that_calibrate_reads(tmp_path, capsys):
    out = tmp_path / "ur5-random.json"
    assert (
        main(["import", "pauljac_ur5_jacobi2025", str(UR5), "--part", "random", "-o", str(out)])
        == 0
    )
    loaded = load_measurements(out)
    assert isinstance(loaded, TrackerSession) and loaded.n_readings == 20
    direct = import_dataset("pauljac_ur5_jacobi2025", UR5, "random")
    assert np.abs(loaded.joints_rad - direct.joints_rad).max() < 1e-9
    assert np.abs(loaded.points_I_mm - direct.points_I_mm).max() < 1e-8
    result = tmp_path / "r.json"
    assert main(["calibrate", str(out), "-o", str(result)]) == 0
    assert "tracker points: 20" in capsys.readouterr().out
    assert result.exists()


def test_a_wrong_folder_names_the_file(tmp_path):
    with pytest.raises(ImportError_, match=r"nominal_ur5_dh_standard\.csv: cannot read"):
        pauljac_ur5_jacobi2025(tmp_path)
    with pytest.raises(ImportError_, match="series: is 'E'"):
        ipa_ur10_landgraf2021(tmp_path, "E")
    assert main(["import", "ipa_ur10_landgraf2021", str(tmp_path), "-o", str(tmp_path / "x")]) == 2


@needs_ur10
def test_ur10_poses_orientation_convention_sigma_and_temperature():
    from multical.kinematics.transforms import rot_x, rot_y

    c = ipa_ur10_landgraf2021(UR10, "C")
    assert c.has_poses and c.pose_mask.all()
    # first row: measurement_rx/ry/rz in deg, intrinsic x-y-z (the source's loader)
    a = np.deg2rad([-90.179563, -20.112975, -90.157388])
    assert c.R_I_probe is not None
    assert np.abs(c.R_I_probe[0] - rot_x(a[0]) @ rot_y(a[1]) @ rot_z(a[2])).max() < 1e-12
    assert c.sigma_rot_rad is not None
    rms_deg = np.sqrt(np.mean(np.square([0.0024569, 0.0065397, 0.008348])))
    assert c.sigma_rot_rad[0] == pytest.approx(np.deg2rad(rms_deg))
    assert c.temperature_C is not None
    assert (c.temperature_C.min(), c.temperature_C.max()) == pytest.approx((21.68, 22.1175))
    # the planned probe frame: Trafo_TM_F_init's rotation (a quarter turn about z) from ROS's
    # tool0 into the DH flange (half a turn about z)
    assert np.abs(c.tool_R_frameN_probe - rot_z(-np.pi / 2)).max() < 2e-3
    # the convention holds on the data: the nominal model with only the frame and the tool
    # fitted leaves milliradians (a wrong Euler order leaves tenths of a radian), and the
    # calibration identifies 27 and the tool (18 errors, target, frame; the probe's turn)
    sub = c.subset(np.arange(300))
    fit = calibrate_tracker(sub, parameters=[])
    assert fit.residual_stats()["rms_orientation_mrad"] < 5.0
    res = calibrate_tracker(sub)
    assert res.rank == 30 and {"dtheta5", "dalpha5"} <= set(res.identified)
    assert res.R_frameN_probe is not None  # the identified probe turn agrees with the plan
    assert np.abs(res.R_frameN_probe - c.tool_R_frameN_probe).max() < 3e-3
    assert res.residual_stats()["rms_orientation_mrad"] < 1.5


@needs_ur10
def test_multical_import_writes_the_ur10_poses(tmp_path):
    out = tmp_path / "ur10-d.json"
    assert main(["import", "ipa_ur10_landgraf2021", str(UR10), "--part", "D", "-o", str(out)]) == 0
    loaded = load_measurements(out)
    direct = ipa_ur10_landgraf2021(UR10, "D")
    assert isinstance(loaded, TrackerSession) and loaded.R_I_probe is not None
    assert direct.R_I_probe is not None and loaded.sigma_rot_rad is not None
    assert direct.sigma_rot_rad is not None
    assert np.abs(loaded.R_I_probe - direct.R_I_probe).max() < 1e-8
    assert np.allclose(loaded.sigma_rot_rad, direct.sigma_rot_rad, rtol=1e-6)
    assert direct.tool_R_frameN_probe is not None
    assert np.allclose(loaded.tool_R_frameN_probe, direct.tool_R_frameN_probe, atol=1e-8)
    assert loaded.temperature_C is not None


@needs_ur10
def test_multical_calibrate_reports_the_ur10_identifiable_set_and_scores(tmp_path, capsys):
    session = tmp_path / "ur10-d.json"
    assert (
        main(["import", "ipa_ur10_landgraf2021", str(UR10), "--part", "D", "-o", str(session)]) == 0
    )
    result = tmp_path / "r.json"
    assert main(["calibrate", str(session), "--model", "lumped", "-o", str(result)]) == 0
    out = " ".join(capsys.readouterr().out.split())  # the console wraps long lines
    assert "tracker points: 632 (632 poses); identified 36 of 48 unknowns" in out
    assert "6 compliances" in out and "held at nominal: dtheta6" in out
    assert main(["score", str(result), str(session)]) == 0
    assert "instrument frame" in capsys.readouterr().out


@needs_ur10
def test_ur10_joint_harmonics_take_out_most_of_the_geometric_floor():
    """Periodic joint errors (1-30 cycles per revolution on every joint, 0.1 mrad prior) on
    300 series-C poses, scored on 300 other C poses: the geometric model's ~0.44 mm falls
    by more than a third."""
    from multical.identify.compliance import joint_harmonics

    c = ipa_ur10_landgraf2021(UR10, "C")
    order = np.random.default_rng(7).permutation(c.n_readings)
    cal, held = c.subset(order[:300]), c.subset(order[300:600])
    comp = joint_harmonics(c.robot.model, tuple(range(1, 7)), tuple(range(1, 31)), 1e-4)
    harm = calibrate_tracker(cal, compliance=comp)
    geo = calibrate_tracker(cal)
    assert harm.success and harm.compliance is not None
    assert harm.compliance.n_params == 360

    def mean_mm(res):
        return np.linalg.norm(res.predict_I_mm(held.joints_rad) - held.points_I_mm, axis=1).mean()

    assert mean_mm(geo) > 0.4
    assert mean_mm(harm) < 0.65 * mean_mm(geo)
