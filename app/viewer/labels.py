"""Where the mounting positions' labels go so that none overlaps another at the default camera.

viser draws a screen-mode label at a fixed size (a 12 CSS px em) wherever the camera is, so
labels of points a few centimetres apart overlap unless they are set apart. Each label goes to
the nearest spot above (and, if need be, beside) its datum whose screen box is clear of the
labels already placed, for every canvas height the dashboard uses (the embedded view is the
smallest). The default camera is the one the view sets for its scene (:func:`frame`: the
fixture and the measured points, seen from the front right and above); a perspective camera's
pixel offsets scale with the canvas height only (the field of view is vertical).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
CAMERA_POSITION_M = (1.6, -1.5, 1.2)  # the server's initial camera, before a view frames
CAMERA_LOOK_AT_M = (0.35, 0.0, 0.35)
FOV_DEG = 75.0  # viser's default vertical field of view
FRAME_MARGIN = 3.5  # the framed points' radius times this fills half the view's height
MIN_RADIUS_M = 0.2


@dataclass(frozen=True)
class Camera:
    """position_m, look_at_m : (3,) in the scene (base frame, m, +z up)."""

    position_m: tuple[float, float, float]
    look_at_m: tuple[float, float, float]


DEFAULT_CAMERA = Camera(CAMERA_POSITION_M, CAMERA_LOOK_AT_M)


def frame(points_m: F64) -> Camera:
    """A camera looking at the centre of ``points_m`` (n, 3) from the default camera's side,
    as far as it takes to hold their bounding sphere (at least ``MIN_RADIUS_M``) with the
    margin ``FRAME_MARGIN``; the default camera without points."""
    pts = np.asarray(points_m, dtype=float).reshape(-1, 3)
    if not len(pts):
        return DEFAULT_CAMERA
    centre = (pts.min(0) + pts.max(0)) / 2
    radius = max(float(np.linalg.norm(pts - centre, axis=1).max()), MIN_RADIUS_M)
    side = np.array(CAMERA_POSITION_M) - np.array(CAMERA_LOOK_AT_M)
    side /= np.linalg.norm(side)
    distance = radius * FRAME_MARGIN / np.tan(np.deg2rad(FOV_DEG) / 2)
    eye = centre + side * distance
    return Camera(
        (float(eye[0]), float(eye[1]), float(eye[2])),
        (float(centre[0]), float(centre[1]), float(centre[2])),
    )


CANVAS_HEIGHTS_PX = (360.0, 800.0)  # the embedded view (about 380) and a full page
EM_PX = 12.0
# candidate offsets from the datum: (lift along up, m; sideways along the camera's right, m),
# nearest first; a label set off its datum gets a leader line (app.viewer.draw)
CANDIDATES_M = sorted(
    ((0.04 + 0.03 * i, side) for i in range(16) for side in (0.0, -0.06, 0.06, -0.12, 0.12,
     -0.18, 0.18, -0.24, 0.24)),
    key=lambda c: c[0] + abs(c[1]),
)  # fmt: skip
MARGIN_PX = 3.0


def project(points_m: F64, height_px: float, camera: Camera = DEFAULT_CAMERA) -> F64:
    """(n, 2) pixel offsets from the canvas centre (x right, y down) of world points (n, 3)
    at ``camera``, +z up."""
    eye, target = np.array(camera.position_m), np.array(camera.look_at_m)
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = np.atleast_2d(points_m) - eye
    depth = rel @ forward
    scale = height_px / 2 / np.tan(np.deg2rad(FOV_DEG) / 2) / depth
    return np.stack([rel @ right * scale, -(rel @ up) * scale], axis=1)


def box(text: str, anchor_px: F64) -> F64:
    """(x0, y0, x1, y1) around a bottom-centre anchored label, larger than its text: 0.62 em
    per character plus 0.5 em, 1.6 em tall."""
    w, h = EM_PX * (0.62 * len(text) + 0.5), EM_PX * 1.6
    x, y = anchor_px
    return np.array([x - w / 2, y - h, x + w / 2, y])


def overlap(a: F64, b: F64, margin: float = 0.0) -> bool:
    return bool(
        a[0] < b[2] + margin
        and b[0] < a[2] + margin
        and a[1] < b[3] + margin
        and b[1] < a[3] + margin
    )


def right_of(camera: Camera) -> F64:
    """(3,) the camera's right direction (unit), +z up."""
    eye, target = np.array(camera.position_m), np.array(camera.look_at_m)
    right = np.cross(target - eye, [0.0, 0.0, 1.0])
    return np.asarray(right / np.linalg.norm(right), dtype=float)


def layout(
    texts: list[str], datums_base_m: F64, up_base: F64, camera: Camera = DEFAULT_CAMERA
) -> F64:
    """(n, 3) offsets in base, m, from each datum (n, 3) in base, m, to its label's anchor:
    the nearest candidate (lifted along ``up_base``, a unit vector, and moved along the
    camera's right) whose box is clear of the labels placed before it at every canvas height;
    the farthest candidate if none is."""
    right = right_of(camera)
    placed: list[dict[float, F64]] = []
    offsets = []
    for text, datum in zip(texts, datums_base_m, strict=True):
        for lift, side in CANDIDATES_M:
            offset = lift * up_base + side * right
            boxes = {h: box(text, project(datum + offset, h, camera)[0]) for h in CANVAS_HEIGHTS_PX}
            if not any(overlap(boxes[h], other[h], MARGIN_PX) for other in placed for h in boxes):
                break
        placed.append(boxes)
        offsets.append(offset)
    return np.array(offsets).reshape(-1, 3)
