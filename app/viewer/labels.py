"""Where the mounting positions' labels go so that none overlaps another at the default camera.

viser draws a screen-mode label at a fixed size (a 12 CSS px em) wherever the camera is, so
labels of points a few centimetres apart overlap unless they are set apart. Each label goes to
the nearest spot above (and, if need be, beside) its datum whose screen box is clear of the
labels already placed, for every canvas height the dashboard uses (the embedded view is the
smallest: there the five datums fall within about 40 x 25 px). The default camera is the
one the viewer sets (``CAMERA_*``); a perspective camera's pixel offsets scale with the canvas
height only (the field of view is vertical).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
CAMERA_POSITION_M = (1.6, -1.5, 1.2)
CAMERA_LOOK_AT_M = (0.35, 0.0, 0.35)
FOV_DEG = 75.0  # viser's default vertical field of view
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


def project(points_m: F64, height_px: float) -> F64:
    """(n, 2) pixel offsets from the canvas centre (x right, y down) of world points (n, 3)
    at the default camera, +z up."""
    eye, target = np.array(CAMERA_POSITION_M), np.array(CAMERA_LOOK_AT_M)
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


def _right() -> F64:
    eye, target = np.array(CAMERA_POSITION_M), np.array(CAMERA_LOOK_AT_M)
    right = np.cross(target - eye, [0.0, 0.0, 1.0])
    return np.asarray(right / np.linalg.norm(right), dtype=float)


def layout(texts: list[str], datums_base_m: F64, up_base: F64) -> F64:
    """(n, 3) offsets in base, m, from each datum (n, 3) in base, m, to its label's anchor:
    the nearest candidate (lifted along ``up_base``, a unit vector, and moved along the
    camera's right) whose box is clear of the labels placed before it at every canvas height;
    the farthest candidate if none is."""
    right = _right()
    placed: list[dict[float, F64]] = []
    offsets = []
    for text, datum in zip(texts, datums_base_m, strict=True):
        for lift, side in CANDIDATES_M:
            offset = lift * up_base + side * right
            boxes = {h: box(text, project(datum + offset, h)[0]) for h in CANVAS_HEIGHTS_PX}
            if not any(overlap(boxes[h], other[h], MARGIN_PX) for other in placed for h in boxes):
                break
        placed.append(boxes)
        offsets.append(offset)
    return np.array(offsets).reshape(-1, 3)
