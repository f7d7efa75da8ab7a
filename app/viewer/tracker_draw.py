"""Draw an uploaded session's readings (:mod:`app.viewer.tracker_points`) onto one browser's
scene, metres, base frame: the readings the model was identified on (circles,
``/tracker/calibration``) and the held-out validation readings (larger diamonds,
``/tracker/held_out``), each coloured by its residual in mm on the view's colour scale, with
its residual vector drawn ``scale`` times its length like the error vectors
(``/tracker/residuals``); one label naming the session, the model and the held-out numbers.
A tracker session's reading is its measured point, its residual ``measured - prediction``
from it; a point-constraint session's is the model's predicted ball centre, its residual
``socket - ball`` from it, and the fitted sockets are drawn too (``/tracker/sockets``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from app.viewer.data import SceneData
from app.viewer.draw import M_PER_MM, Registry

SHAPE_CALIBRATION = "circle"
SHAPE_HELD_OUT = "diamond"


def label(data: SceneData) -> str:
    """The session's label: its model, the quantity and unit, the held-out mean and max."""
    t = data.tracker
    if t is None:
        return ""
    mean, top = t.held_out_mean_mm, t.held_out_max_mm
    numbers = (
        f", held out mean {mean:.3f}, max {top:.3f}" if mean is not None and top is not None else ""
    )
    what = "point-constraint" if t.kind == "constraints" else "tracker"
    return f"{what} session {t.session_id}, {t.model}: residual, mm{numbers}"


def tracker(scene: Any, reg: Registry, data: SceneData, scale: float) -> None:
    """The uploaded session's readings and residuals (no uploaded session: nothing)."""
    reg.drop_prefix("/tracker")
    t = data.tracker
    if t is None or not len(t.held_out):
        return
    measured_m = (t.anchor_base_mm * M_PER_MM).astype(np.float32)
    residual_m = (t.residual_base_mm * M_PER_MM).astype(np.float32)  # constraints: to the socket
    rgb = data.scale.colours(t.residual_mm)
    extra = {"session_id": t.session_id, "version_id": t.version_id, "model": t.model}
    for name, part, shape, size, mean, top in (
        ("/tracker/calibration", ~t.held_out, SHAPE_CALIBRATION, 0.014,
         t.calibration_mean_mm, t.calibration_max_mm),
        ("/tracker/held_out", t.held_out, SHAPE_HELD_OUT, 0.022,
         t.held_out_mean_mm, t.held_out_max_mm),
    ):  # fmt: skip
        scene.add_point_cloud(
            name, points=measured_m[part], colors=rgb[part], point_size=size,
            point_shape=shape, precision="float32",
        )  # fmt: skip
        reg.add(name, "point_cloud", int(part.sum()), mean_mm=mean, max_mm=top, **extra)
    sockets_m = (t.sockets_base_mm * M_PER_MM).astype(np.float32)
    if len(sockets_m):
        scene.add_point_cloud(
            "/tracker/sockets", points=sockets_m, colors=np.full((len(sockets_m), 3), 40, np.uint8),
            point_size=0.03, point_shape="square", precision="float32",
        )  # fmt: skip
        reg.add("/tracker/sockets", "point_cloud", len(sockets_m), **extra)
    tips = measured_m + residual_m * np.float32(scale)
    segments = np.stack([measured_m, tips], axis=1).astype(np.float32)
    scene.add_line_segments(
        "/tracker/residuals", points=segments, colors=np.repeat(rgb[:, None], 2, axis=1),
        thickness=0.003,
    )  # fmt: skip
    reg.add("/tracker/residuals", "line_segments", len(segments), scale=scale)
    text = label(data)
    top_m = measured_m.max(0)
    at = np.array([measured_m[:, 0].mean(), measured_m[:, 1].mean(), top_m[2] + 0.05])
    scene.add_label("/tracker/label", text, position=at, anchor="bottom-center")
    reg.add("/tracker/label", "label", text=text, position_m=at.tolist())
