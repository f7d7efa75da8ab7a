"""Draw :class:`SceneData` onto a viser scene. The scene is in metres (viser's default camera
suits metres), base frame; W-frame things hang under ``/fixture`` posed by ``T_base_W``.

Every node added here is recorded in a :class:`Registry` (name, kind, point count): the
``/api/v1/viewer/scene`` endpoint reports it, since the viser server lives in the app process.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.viewer.data import SceneData

M_PER_MM = 1e-3
COLOR_MEASURED = (30, 110, 230)
COLOR_NOMINAL = (150, 150, 150)
COLOR_CALIBRATED = (40, 170, 90)
COLOR_LINK = (230, 140, 30)
COLOR_JOINT = (60, 60, 70)
COLOR_PLATE = (170, 175, 185)
COLOR_DEVICE = (200, 40, 60)


@dataclass
class Registry:
    """Name -> {kind, points}: what this module put into the scene."""

    nodes: dict[str, dict[str, Any]] = field(default_factory=dict)

    def add(self, name: str, kind: str, points: int = 0) -> None:
        self.nodes[name] = {"name": name, "kind": kind, "points": int(points)}

    def drop_prefix(self, prefix: str) -> None:
        for name in [n for n in self.nodes if n.startswith(prefix)]:
            del self.nodes[name]


def wxyz_from_R(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3, 3)."""
    from viser import transforms as vtf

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


def error_colors(error_mm: NDArray[np.float32], top_mm: float) -> NDArray[np.uint8]:
    """(m, 3) green (0) -> yellow (top/2) -> red (>= top) for errors (m,) in mm."""
    t = np.clip(error_mm / max(top_mm, 1e-9), 0.0, 1.0)[:, None]
    green, yellow, red = np.array([40, 170, 60]), np.array([240, 200, 30]), np.array([210, 40, 40])
    low = green + (yellow - green) * np.clip(2 * t, 0, 1)
    high = yellow + (red - yellow) * np.clip(2 * t - 1, 0, 1)
    return np.where(t < 0.5, low, high).astype(np.uint8)


def fixture(scene: Any, reg: Registry, data: SceneData) -> None:
    """The plate, its five labelled mounting positions and the device at the home position."""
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
        scene.add_cylinder(
            name, radius=0.018, height=0.03, color=(90, 95, 110), position=datum - [0, 0, 0.03]
        )
        scene.add_label(name + "/label", f"position {j}", position=(0.0, 0.0, 0.06))
        reg.add(name, "cylinder")
        reg.add(name + "/label", "label")
    home = p[min(max(data.home_position, 1), len(p)) - 1]
    scene.add_box(
        "/fixture/device", dimensions=(0.07, 0.07, 0.05), color=COLOR_DEVICE, position=home
    )
    scene.add_label(
        "/fixture/device/label", f"device (home, position {data.home_position})",
        position=(0.0, 0.0, 0.1),
    )  # fmt: skip
    reg.add("/fixture/device", "box")


def robot(scene: Any, reg: Registry, data: SceneData, index: int) -> None:
    """The robot at configuration ``index`` of the session: cylinders between link frames."""
    from multical.kinematics.mdh import fk_frames

    reg.drop_prefix("/robot")
    q = data.joints_rad[index] if len(data.joints_rad) else np.zeros(data.tcp_mdh.shape[0])
    frames = fk_frames(data.tcp_mdh, q[None, :])[0]  # (N, 4, 4) T_base_i
    origins = np.vstack([np.zeros(3), frames[:, :3, 3]]) * M_PER_MM
    # A vertical pedestal from the floor to the first joint, then one cylinder per link.
    for i in range(len(origins) - 1):
        a, b = origins[i], origins[i + 1]
        length = float(np.linalg.norm(b - a))
        name = f"/robot/link_{i + 1}"
        if length > 1e-4:
            scene.add_cylinder(
                name,
                radius=0.035 if i < 3 else 0.025,
                height=length,
                color=COLOR_LINK,
                wxyz=_z_to(b - a),
                position=(a + b) / 2,
            )
            reg.add(name, "cylinder")
        scene.add_icosphere(
            f"/robot/joint_{i + 1}", radius=0.045 if i < 3 else 0.032, color=COLOR_JOINT,
            position=a,
        )  # fmt: skip
        reg.add(f"/robot/joint_{i + 1}", "icosphere")
    scene.add_icosphere("/robot/ball", radius=0.0125, color=(240, 240, 240), position=origins[-1])
    reg.add("/robot/ball", "icosphere")


def clouds(scene: Any, reg: Registry, data: SceneData) -> None:
    """Measured (W mapped by T_base_W), nominal and calibrated TCPs of the session."""
    for name, pts, color in (
        ("/clouds/measured", data.measured_mm, COLOR_MEASURED),
        ("/clouds/nominal", data.nominal_mm, COLOR_NOMINAL),
        ("/clouds/calibrated", data.calibrated_mm, COLOR_CALIBRATED),
    ):
        scene.add_point_cloud(
            name,
            points=(pts * np.float32(M_PER_MM)).astype(np.float32),
            colors=color,
            point_size=0.012,
            point_shape="circle",
            precision="float32",
        )
        reg.add(name, "point_cloud", len(pts))


def error_map(scene: Any, reg: Registry, data: SceneData, scale: float) -> float:
    """Error points coloured by magnitude and error vectors scaled by ``scale``; returns the
    colour scale's top (mm)."""
    err = data.error_mm
    top_mm = max(float(data.alarm_level_mm), float(err.max()) if len(err) else 0.0)
    pts = (data.error_points_mm * np.float32(M_PER_MM)).astype(np.float32)
    scene.add_point_cloud(
        "/errors/points",
        points=pts,
        colors=error_colors(err, top_mm),
        point_size=0.016,
        point_shape="circle",
        precision="float32",
    )
    reg.add("/errors/points", "point_cloud", len(pts))
    tips = pts + (data.error_vectors_mm * np.float32(M_PER_MM * scale)).astype(np.float32)
    segments = np.stack([pts, tips], axis=1).astype(np.float32)  # (m, 2, 3)
    if len(segments):
        scene.add_line_segments(
            "/errors/vectors", points=segments, colors=(210, 40, 40), thickness=0.002
        )
        reg.add("/errors/vectors", "line_segments", len(segments))
    return top_mm
