"""Draw :class:`SceneData` onto a viser scene. The scene is in metres (viser's default camera
suits metres), base frame; W-frame things hang under ``/fixture`` posed by ``T_base_W``.

Every node added here is recorded in a :class:`Registry` (name, kind, point count): the
``/api/v1/viewer/scene`` endpoint reports it per browser (the viser server runs in the viewer
process). ``scene`` is one browser's client-scoped scene (``ClientHandle.scene``).

Labels: one short label per mounting position ("P1".."P5", "home" and "next" added where the
device stays and where to mount next), lifted apart so that none overlaps another at the
view's default camera (app/viewer/labels.py; tests/dashboard/test_viewer.py projects them).
Errors: the measured error points and vectors (``/errors``), a check's device offset
(``/device_offset``) and the model error map over the work volume (``/error_map/grid``), all
on the one colour scale drawn as ``/legend`` (app/viewer/colours.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from viser import transforms as vtf

from app.viewer import colours, labels
from app.viewer.data import SceneData
from multical.kinematics.mdh import fk_frames
from multical.planning.collision import Cell as PlanningCell
from multical.planning.collision import body_layout, robot_capsules

M_PER_MM = 1e-3
# the session's clouds: off the error scale's colours (app/viewer/colours.py says why)
COLOR_MEASURED = colours.SESSION_MEASURED
COLOR_NOMINAL = colours.SESSION_NOMINAL
COLOR_CALIBRATED = colours.SESSION_CALIBRATED
COLOR_LINK = (230, 140, 30)
COLOR_JOINT = (60, 60, 70)
COLOR_PLATE = (170, 175, 185)
COLOR_DEVICE = (200, 40, 60)
COLOR_POSITION = (90, 95, 110)
COLOR_NEXT = (250, 200, 0)


@dataclass
class Registry:
    """Name -> {kind, points}: what this module put into the scene."""

    nodes: dict[str, dict[str, Any]] = field(default_factory=dict)

    def add(self, name: str, kind: str, points: int = 0, **extra: Any) -> None:
        self.nodes[name] = {"name": name, "kind": kind, "points": int(points), **extra}

    def drop_prefix(self, prefix: str) -> None:
        for name in [n for n in self.nodes if n.startswith(prefix)]:
            del self.nodes[name]


def wxyz_from_R(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3, 3)."""
    return np.asarray(vtf.SO3.from_matrix(R).wxyz, dtype=float)


def _z_to(direction: NDArray[np.float64]) -> NDArray[np.float64]:
    """Quaternion turning +z onto ``direction`` (3,)."""
    z = np.array([0.0, 0.0, 1.0])
    u = direction / np.linalg.norm(direction)
    axis = np.cross(z, u)
    s, c = np.linalg.norm(axis), float(z @ u)
    if s < 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0]) if c > 0 else np.array([0.0, 1.0, 0.0, 0.0])
    half = np.arctan2(s, c) / 2
    return np.concatenate([[np.cos(half)], np.sin(half) * axis / s])


def position_labels(data: SceneData) -> list[tuple[int, str, NDArray[np.float64]]]:
    """(position, text, anchor in W, m) for each mounting position's label, lifted apart so
    that none overlaps another at the default camera (:mod:`app.viewer.labels`)."""
    p = data.fixture_W_mm.astype(float) * M_PER_MM
    texts = []
    for j in range(1, len(p) + 1):
        text = f"P{j}"
        if j == data.home_position:
            text += " home"
        if j == data.next_position:
            text += " next"
        texts.append(text)
    T = data.T_base_W
    datums_base = p @ T[:3, :3].T + T[:3, 3] * M_PER_MM
    offsets_W = labels.layout(texts, datums_base, T[:3, 2], data.camera) @ T[:3, :3]  # R^T
    return [
        (j, text, datum + offset)
        for j, (text, datum, offset) in enumerate(zip(texts, p, offsets_W, strict=True), start=1)
    ]


def fixture(scene: Any, reg: Registry, data: SceneData) -> None:
    """The plate, its five labelled mounting positions and the device at the home position;
    nothing for a cell without a fixture."""
    if not len(data.fixture_W_mm):
        return
    T = data.T_base_W
    scene.add_frame(
        "/fixture",
        wxyz=wxyz_from_R(T[:3, :3]),
        position=T[:3, 3] * M_PER_MM,
        show_axes=True,
        axes_length=0.08,
        axes_radius=0.003,
    )
    reg.add("/fixture", "frame")
    p = data.fixture_W_mm.astype(float) * M_PER_MM
    lo, hi = p.min(0) - 0.06, p.max(0) + 0.06
    centre = (lo + hi) / 2
    scene.add_box(
        "/fixture/plate",
        dimensions=(hi[0] - lo[0], hi[1] - lo[1], 0.015),
        color=COLOR_PLATE,
        position=(centre[0], centre[1], p[:, 2].min() - 0.05),
    )
    reg.add("/fixture/plate", "box")
    for j, datum in enumerate(p, start=1):
        name = f"/fixture/position_{j}"
        is_next = j == data.next_position
        scene.add_cylinder(
            name, radius=0.03 if is_next else 0.018, height=0.03,
            color=COLOR_NEXT if is_next else COLOR_POSITION, position=datum - [0, 0, 0.03],
        )  # fmt: skip
        reg.add(name, "cylinder", highlighted=is_next)
    placed = position_labels(data)
    leaders = np.array([[p[j - 1], anchor] for j, _, anchor in placed], dtype=np.float32)
    scene.add_line_segments(
        "/fixture/leaders", points=leaders, colors=COLOR_POSITION, thickness=0.002
    )
    reg.add("/fixture/leaders", "line_segments", len(leaders))
    for j, text, anchor in placed:
        name = f"/fixture/label_{j}"
        scene.add_label(name, text, position=anchor, anchor="bottom-center")
        world_m = T[:3, :3] @ anchor + T[:3, 3] * M_PER_MM
        datum_m = T[:3, :3] @ p[j - 1] + T[:3, 3] * M_PER_MM
        reg.add(
            name, "label", text=text, anchor="bottom-center",
            position_m=world_m.tolist(), datum_m=datum_m.tolist(),
        )  # fmt: skip
    home = p[min(max(data.home_position, 1), len(p)) - 1]
    scene.add_box(
        "/fixture/device", dimensions=(0.07, 0.07, 0.05), color=COLOR_DEVICE, position=home
    )
    reg.add("/fixture/device", "box")


def robot(scene: Any, reg: Registry, data: SceneData, index: int) -> None:
    """The robot at configuration ``index`` of the session (none: the arm upright), drawn
    from its own kinematics: the base column, then one cylinder per link part of its MDH
    table with the collision model's radius (``multical.planning.collision.body_layout``:
    a UR shows its wrist offsets, a KUKA its shoulder and elbow offsets), a sphere at every
    joint, the rod and the ball."""

    reg.drop_prefix("/robot")
    n = data.tcp_mdh.shape[0]
    if len(data.joints_rad):
        q = data.joints_rad[index]
    else:
        q = data.home_rad if data.home_rad is not None else np.zeros(n)
    radii = data.capsule_radii_mm
    cell = PlanningCell(
        np.eye(4),
        np.zeros((1, 3)),
        link_radii_mm=None if radii is None else (radii[0], radii[1], radii[2]),
        base_radius_mm=None if radii is None else radii[3],
    )
    layout = body_layout(data.tcp_mdh, data.rod, cell)
    a, b, r = robot_capsules(data.tcp_mdh, data.rod, np.asarray(q, float)[None, :], cell)
    base_top = np.array([0.0, 0.0, float(data.tcp_mdh[0, 1])])
    starts = np.vstack([np.zeros(3), a[0]]) * M_PER_MM
    ends = np.vstack([base_top, b[0]]) * M_PER_MM
    widths = np.concatenate([[layout.base_radius_mm], r]) * M_PER_MM
    names = ("base", *layout.names)
    for i, (p0, p1) in enumerate(zip(starts, ends, strict=True)):
        length = float(np.linalg.norm(p1 - p0))
        name = f"/robot/link_{i + 1}"
        rod_part = names[i].startswith("rod")
        radius = float(widths[i]) * (1.0 if rod_part else 0.6)  # the capsule bounds the link
        if length > 1e-4:
            scene.add_cylinder(
                name,
                radius=radius,
                height=length,
                color=(200, 200, 205) if rod_part else COLOR_LINK,
                wxyz=_z_to(p1 - p0),
                position=(p0 + p1) / 2,
            )
            reg.add(name, "cylinder", body=names[i])
        if not rod_part:
            scene.add_icosphere(
                f"/robot/joint_{i + 1}", radius=radius * 1.15, color=COLOR_JOINT, position=p1
            )
            reg.add(f"/robot/joint_{i + 1}", "icosphere")
    tip = fk_frames(data.tcp_mdh, np.asarray(q, float)[None, :])[0][-1, :3, 3] * M_PER_MM
    scene.add_icosphere("/robot/ball", radius=0.0125, color=(240, 240, 240), position=tip)
    reg.add("/robot/ball", "icosphere", model=data.model)


def clouds(scene: Any, reg: Registry, data: SceneData) -> None:
    """Measured (W mapped by T_base_W), nominal and calibrated TCPs of the session: magenta
    diamonds, grey circles, pink squares, none of them a colour of the error scale."""
    for name, pts, color, shape in (
        ("/clouds/measured", data.measured_mm, COLOR_MEASURED, "diamond"),
        ("/clouds/nominal", data.nominal_mm, COLOR_NOMINAL, "circle"),
        ("/clouds/calibrated", data.calibrated_mm, COLOR_CALIBRATED, "square"),
    ):
        scene.add_point_cloud(
            name,
            points=(pts * np.float32(M_PER_MM)).astype(np.float32),
            colors=color,
            point_size=0.012,
            point_shape=shape,
            precision="float32",
        )
        reg.add(name, "point_cloud", len(pts))


def error_map(scene: Any, reg: Registry, data: SceneData, scale: float) -> None:
    """The measured error points and vectors (the page's quantity) on the colour scale, the
    vectors drawn ``scale`` times their length; a check's device offset as a vector at the
    device."""
    e = data.errors
    pts = (e.points_mm * M_PER_MM).astype(np.float32)
    colours = data.scale.colours(e.error_mm)
    scene.add_point_cloud(
        "/errors/points",
        points=pts,
        colors=colours,
        point_size=0.016,
        point_shape="circle",
        precision="float32",
    )
    reg.add("/errors/points", "point_cloud", len(pts), max_mm=_max(e.error_mm))
    tips = pts + (e.vectors_mm * M_PER_MM * scale).astype(np.float32)
    segments = np.stack([pts, tips], axis=1).astype(np.float32)  # (m, 2, 3)
    if len(segments):
        scene.add_line_segments(
            "/errors/vectors", points=segments, colors=np.repeat(colours[:, None], 2, axis=1),
            thickness=0.003,
        )  # fmt: skip
        reg.add("/errors/vectors", "line_segments", len(segments))
    device_offset(scene, reg, data, scale)


def _max(values: NDArray[np.float64]) -> float | None:
    return float(values.max()) if len(values) else None


def device_offset(scene: Any, reg: Registry, data: SceneData, scale: float) -> None:
    """A check's device translation (how far the device moved since the baseline), drawn from
    the device at the home position, ``scale`` times its length, with its value in mm."""
    reg.drop_prefix("/device_offset")
    v = data.errors.device_vector_mm
    if v is None or not len(data.fixture_W_mm):
        return
    T = data.T_base_W
    home = data.fixture_W_mm[min(max(data.home_position, 1), len(data.fixture_W_mm)) - 1]
    start = (T[:3, :3] @ home.astype(float) + T[:3, 3]) * M_PER_MM + np.array([0, 0, 0.03])
    end = start + v * M_PER_MM * scale
    offset_mm = float(np.linalg.norm(v))
    scene.add_line_segments(
        "/device_offset/vector", points=np.array([[start, end]], dtype=np.float32),
        colors=COLOR_DEVICE, thickness=0.004,
    )  # fmt: skip
    scene.add_label(
        "/device_offset/label", f"device offset {offset_mm:.3f} mm",
        position=end + np.array([0, 0, 0.02]), anchor="bottom-center",
    )  # fmt: skip
    reg.add("/device_offset/vector", "line_segments", 1, offset_mm=offset_mm)
    reg.add("/device_offset/label", "annotation", text=f"device offset {offset_mm:.3f} mm")


def model_map(scene: Any, reg: Registry, data: SceneData) -> None:
    """The active version's predicted error against the nominal model over the work volume:
    a point per grid configuration at the predicted ball centre, on the colour scale."""
    m = data.model_map
    if m is None:
        return
    scene.add_point_cloud(
        "/error_map/grid",
        points=(m.points_mm * M_PER_MM).astype(np.float32),
        colors=data.scale.colours(m.error_mm),
        point_size=0.014,
        point_shape="circle",
        precision="float32",
    )
    reg.add(
        "/error_map/grid", "point_cloud", len(m.points_mm), version=m.version,
        max_mm=m.max_mm, median_mm=m.median_mm,
    )  # fmt: skip


LEGEND_SEGMENTS = 24


def legend(scene: Any, reg: Registry, data: SceneData) -> None:
    """The colour scale as a bar standing left of the framed points (the panel is on the
    right), with its values in mm and the robot's warning and alarm levels marked (the
    panel's legend says the same)."""
    sc, cam = data.scale, data.camera
    target, eye = np.array(cam.look_at_m), np.array(cam.position_m)
    radius = float(np.linalg.norm(eye - target)) * np.tan(np.deg2rad(labels.FOV_DEG) / 2)
    radius /= labels.FRAME_MARGIN
    right = labels.right_of(cam)
    height = 2.0 * radius
    bottom = target - right * 1.8 * radius - np.array([0.0, 0.0, height / 2])
    step = height / LEGEND_SEGMENTS
    values = (np.arange(LEGEND_SEGMENTS) + 0.5) / LEGEND_SEGMENTS * sc.max_mm
    width = max(0.04 * radius, 0.006)
    for k, colour in enumerate(sc.colours(values)):
        rgb = (int(colour[0]), int(colour[1]), int(colour[2]))
        scene.add_box(
            f"/legend/bar_{k}", dimensions=(width, width, step), color=rgb,
            position=bottom + np.array([0.0, 0.0, (k + 0.5) * step]),
        )  # fmt: skip
    reg.add("/legend/bar", "legend", LEGEND_SEGMENTS, max_mm=sc.max_mm,
            ticks_mm=list(sc.ticks_mm), warning_mm=sc.warning_mm, alarm_mm=sc.alarm_mm)  # fmt: skip
    for tick in sc.ticks_mm:
        at = bottom + np.array([0.0, 0.0, tick / sc.max_mm * height]) + right * width
        scene.add_label(f"/legend/tick_{tick:g}", f"{tick:g} mm", position=at,
                        anchor="center-left")  # fmt: skip
        reg.add(f"/legend/tick_{tick:g}", "legend_label", text=f"{tick:g} mm")
    for name, level in (("warning", sc.warning_mm), ("alarm", sc.alarm_mm)):
        if level <= sc.max_mm:
            at = bottom + np.array([0.0, 0.0, level / sc.max_mm * height])
            scene.add_line_segments(
                f"/legend/{name}", points=np.array([[at - right * width, at + right * width * 1.5]],
                dtype=np.float32), colors=(210, 40, 40) if name == "alarm" else (240, 170, 20),
                thickness=0.003,
            )  # fmt: skip
            reg.add(f"/legend/{name}", "legend_mark", level_mm=level)
    title = bottom + np.array([0.0, 0.0, height + 0.02])
    quantities = ["TCP error"]
    quantities += ["correction"] if data.program is not None else []
    if data.tracker is not None:
        kind = "constraint" if data.tracker.kind == "constraints" else "tracker"
        quantities.append(f"{kind} residual")
    text = f"{', '.join(quantities[:-1])} and {quantities[-1]}" if len(quantities) > 1 else ""
    text = f"{text or quantities[0]}, mm"
    scene.add_label("/legend/title", text, position=title, anchor="bottom-center")
    reg.add("/legend/title", "legend_label", text=text)
