"""A stored compensated program's targets as the 3D view draws them
(``app.viewer.program_targets``), held to the library directly: a RAPID module's nominal tool
points are the nominal model's at the joints the module was written from, and each correction
is the calibrated model's error there; a target set's compensated points are
``multical.compensation.compensate``'s corrected targets, an unreachable target marked and
left out of the max. Then drawn onto a real viser scene from the database (``data.load``):
one point per target, the unreachable one apart, the legend's numbers the same."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest
import viser
from sqlalchemy import Engine

import multical
from app.auth import service as auth
from app.db import Database, make_engine
from app.migrate import upgrade
from app.models import Cell, User
from app.programs import compute
from app.programs import service as programs
from app.programs.schemas import TargetIn
from app.robots import service as robots
from app.robots.schemas import ParameterVersionCreate, RobotCreate
from app.viewer import data, draw, program_draw, program_targets
from app.viewer.access import ViewPath, parse_view
from multical.compensation import compensate, compensate_program, target_frames
from multical.compensation.programs import parse_joint_targets
from multical.kinematics.mdh import fk_pose
from multical.simulate import simulate_session
from tests.app.programs.controllers import calibrated, program
from tests.app.programs.targets import JOINTS_DEG, known_targets
from tests.compensation import programs_support as ps

UNREACHABLE_MM = [5000.0, 0.0, 300.0]  # five metres out: no TX90 reaches it


def test_a_rapid_modules_points_and_corrections_against_the_library() -> None:
    result_doc = calibrated("abb_irb2600", 3)
    lib = multical.load_result(result_doc)
    text, _ = program("rapid", result_doc)
    out = compensate_program(text, "rapid", lib, lib.nominal)
    pts = program_targets.target_points("rapid", text, out.text)
    assert list(pts.names) == [t.name for t in out.targets]
    assert pts.reachable.all() and pts.n_unreachable == 0
    inline = next(n for n in pts.names if n not in ps.RAPID_JOINTS_DEG)
    for i, name in enumerate(pts.names):
        q_deg, tool = ps.RAPID_JOINTS_DEG[name if name != inline else "inline"]
        T_flange_tool = ps.RAPID_TOOL if tool == "tGun" else np.eye(4)
        q = np.deg2rad(q_deg)[None]
        nominal = (fk_pose(lib.nominal.mdh, q)[0] @ T_flange_tool)[:3, 3]
        calibrated_there = (fk_pose(lib.robot.mdh, q)[0] @ T_flange_tool)[:3, 3]
        # the module holds its numbers to 0.01 mm
        assert np.abs(pts.nominal_base_mm[i] - nominal).max() < 0.006, name
        # the compensated joints are within a few mrad of the program's: the correction is
        # the calibrated model's error there, |TCP(calibrated) - TCP(nominal)|
        error_mm = float(np.linalg.norm(calibrated_there - nominal))
        assert error_mm > 0.1, name  # a correction to see
        assert abs(pts.correction_mm[i] - error_mm) < 0.02, (name, pts.correction_mm[i], error_mm)
    c = pts.correction_mm
    assert pts.max_correction_mm == pytest.approx(c.max())
    assert pts.mean_correction_mm == pytest.approx(c.mean())


@pytest.mark.parametrize("fmt", ["rapid", "urscript"])
def test_joint_targets_compensated_as_nominal_are_among_the_points(fmt: str) -> None:
    # they were left out (only the Cartesian targets were read), so a program's largest
    # correction could be a joint target's that the view and the robot page did not show
    model = {"rapid": "abb_irb2600", "urscript": "ur5e"}[fmt]
    result_doc = calibrated(model, 3)
    lib = multical.load_result(result_doc)
    text = ps.rapid_joint_program(lib) if fmt == "rapid" else ps.ur_joint_program(lib)
    out = compensate_program(text, fmt, lib, lib.nominal, joint_targets="nominal")  # type: ignore[arg-type]
    cartesian = program_targets.target_points(fmt, text, out.text)
    pts = program_targets.target_points(fmt, text, out.text, lib.nominal.mdh)
    joints = parse_joint_targets(text, fmt)  # type: ignore[arg-type]
    assert joints and len(pts.names) == len(cartesian.names) + len(joints)
    assert list(pts.names) == [t.name for t in out.targets]  # the compensation's text order
    for t in joints:
        i = pts.names.index(t.name)
        q = t.q_rad()[None]
        nominal = (fk_pose(lib.nominal.mdh, q)[0] @ t.T_flange_tool)[:3, 3]
        np.testing.assert_allclose(pts.nominal_base_mm[i], nominal, atol=1e-9)
        # the compensated joints take the calibrated robot to that point; the nominal model
        # puts them about the calibrated model's error away from it
        error_mm = float(np.linalg.norm((fk_pose(lib.robot.mdh, q)[0] @ t.T_flange_tool)[:3, 3]
                                        - nominal))  # fmt: skip
        assert error_mm > 0.1, t.name
        assert abs(pts.correction_mm[i] - error_mm) < 0.02, (t.name, pts.correction_mm[i])
    assert pts.max_correction_mm is not None


@dataclass(frozen=True)
class Stored:
    engine: Engine
    robot_id: int
    program_id: int
    result: dict[str, object]
    targets: list[TargetIn]


@pytest.fixture(scope="module")
def stored(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stored]:
    """A TX90 with an active version and a target set stored with it: two reachable targets
    and one out of reach, compensated and kept by the service."""
    url = f"sqlite:///{tmp_path_factory.mktemp('program') / 'multical.sqlite3'}"
    upgrade(url)
    engine = make_engine(url, pool_size=2)
    session, _ = simulate_session(per_position=6, seed=3)
    result = multical.calibrate(session).to_dict()
    reach = [TargetIn.model_validate(t) for t in known_targets(result, JOINTS_DEG)]
    far = TargetIn(name="far", x_mm=UNREACHABLE_MM[0], y_mm=UNREACHABLE_MM[1],
                   z_mm=UNREACHABLE_MM[2])  # fmt: skip
    targets = [reach[0], far, reach[1]]
    with Database(engine).session(write=True) as db:
        admin = auth.create_user(db, "ada", "password-ada-admin", "admin", None)
        cell = Cell(name="cell-program")
        db.add(cell)
        db.flush()
        robot = robots.create_robot(db, RobotCreate(cell_id=cell.id, name="tx90-program"))
        version = robots.create_parameter_version(
            db, robot, ParameterVersionCreate(result=result), admin.id
        )
        version.status = "active"  # arranged: the approval gate is not under test here
        db.flush()
        out = compute.compute(compute.basis(db, robot.id, None, "version_id"), targets)
        actor = db.get(User, admin.id)
        assert actor is not None
        kept = programs.store(db, out, targets, "three targets", actor)
        db.commit()
        ids = robot.id, kept.id
    yield Stored(engine, ids[0], ids[1], result, targets)
    engine.dispose()


def test_a_target_sets_points_against_the_library(stored: Stored) -> None:
    with Database(stored.engine).session(write=False) as db:
        shown = program_targets.load(db, stored.robot_id, stored.program_id)
        assert program_targets.load(db, stored.robot_id + 1, stored.program_id) is None
    assert shown is not None and shown.kind == "targets" and shown.version == 1
    lib = multical.load_result(stored.result)
    given = np.array([[t.x_mm, t.y_mm, t.z_mm] for t in stored.targets])
    rpy_rad = np.array([np.deg2rad(t.rpy_deg() or (180.0, 0.0, 0.0)) for t in stored.targets])
    seed_rad = np.deg2rad([t.seed_joints_deg or [0.0] * 6 for t in stored.targets])
    expected = compensate(lib, target_frames(given, rpy_rad), seed_rad)
    pts = shown.points
    assert pts.names == ("p0", "far", "p1")
    assert pts.reachable.tolist() == expected.reachable.tolist() == [True, False, True]
    assert pts.n_unreachable == 1
    np.testing.assert_allclose(pts.nominal_base_mm, given)
    ok = expected.reachable
    corrected = expected.corrected_T_base_tcp[ok, :3, 3]
    np.testing.assert_allclose(pts.compensated_base_mm[ok], corrected, atol=1e-9)
    assert np.isnan(pts.compensated_base_mm[1]).all() and np.isnan(pts.correction_mm[1])
    corrections = np.linalg.norm(corrected - given[ok], axis=1)
    assert corrections.min() > 0.05  # the version corrects something
    assert pts.max_correction_mm == pytest.approx(corrections.max())
    assert pts.mean_correction_mm == pytest.approx(corrections.mean())
    with Database(stored.engine).session(write=False) as db:
        summary = program_targets.summaries(db, [stored.program_id])[stored.program_id]
    assert summary == program_targets.Summary(
        pts.max_correction_mm, pts.mean_correction_mm, 1, None
    )


@pytest.fixture(scope="module")
def server() -> Iterator[viser.ViserServer]:
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def test_the_view_draws_every_target_on_the_scale(
    stored: Stored, server: viser.ViserServer
) -> None:
    with Database(stored.engine).session(write=False) as db:
        scene = data.load(db, stored.robot_id, None, stored.program_id)
        plain = data.load(db, stored.robot_id, None)
        with_program = data.stamp(db, stored.robot_id, None, stored.program_id)
        without = data.stamp(db, stored.robot_id, None)
    assert scene.program is not None and plain.program is None
    assert with_program != without  # a recompensation redraws the view (its version changes)
    pts = scene.program.points
    top = pts.max_correction_mm
    assert top is not None and scene.scale.max_mm >= top  # the scale covers the corrections
    server.scene.reset()
    reg = draw.Registry()
    program_draw.program(server.scene, reg, scene, 100.0)
    draw.legend(server.scene, reg, scene)
    nodes = reg.nodes
    assert nodes["/program/nominal"]["points"] == 2
    assert nodes["/program/compensated"]["points"] == 2
    assert nodes["/program/corrections"]["points"] == 2
    assert nodes["/program/unreachable"]["points"] == 1
    assert nodes["/program/compensated"]["max_mm"] == top
    label = nodes["/program/label"]["text"]
    assert label == f"three targets (v1): correction, mm, max {top:.3f}", label
    assert nodes["/legend/title"]["text"] == "TCP error and correction, mm"


def test_the_view_path_carries_the_program() -> None:
    view = ViewPath(3, None, True, 9)
    assert view.path() == "view/3/latest/embed/program/9"
    assert parse_view(view.path() + "/assets/index.js") == (view, "assets/index.js")
    assert parse_view(view.path()) == (view, "")
    # without one, as before; a file named like the part is the client's, not a program
    assert parse_view("view/3/7/full/") == (ViewPath(3, 7, False), "")
    assert parse_view("view/3/7/full/program/x.js") == (ViewPath(3, 7, False), "program/x.js")
