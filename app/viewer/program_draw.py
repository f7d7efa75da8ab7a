"""Draw a compensated program's targets (:mod:`app.viewer.program_targets`) onto one
browser's scene, metres, base frame: the nominal points (brown circles), the compensated
points (squares) and the corrections (lines from the nominal point along the correction,
drawn ``scale`` times their length like the error vectors), both coloured by the correction
in mm on the view's colour scale; unreachable targets as red stars at their nominal point;
one label naming the program and the quantity ("correction, mm")."""

from __future__ import annotations

from typing import Any

import numpy as np

from app.viewer import colours
from app.viewer.data import SceneData
from app.viewer.draw import M_PER_MM, Registry


def label(data: SceneData) -> str:
    """The program's label in the scene: its name, the quantity and unit, the max."""
    p = data.program
    if p is None:
        return ""
    top = p.points.max_correction_mm
    most = f", max {top:.3f}" if top is not None else ""
    return f"{p.name} (v{p.version}): correction, mm{most}"


def program(scene: Any, reg: Registry, data: SceneData, scale: float) -> None:
    """The program's targets (none picked: nothing)."""
    reg.drop_prefix("/program")
    p = data.program
    if p is None or not len(p.points.reachable):
        return
    pts, ok = p.points, p.points.reachable
    nominal_m = (pts.nominal_base_mm * M_PER_MM).astype(np.float32)
    compensated_m = (pts.compensated_base_mm[ok] * M_PER_MM).astype(np.float32)
    correction_mm = pts.correction_mm[ok]
    rgb = data.scale.colours(correction_mm)
    extra = {"program_id": p.program_id, "program_kind": p.kind, "version": p.version}
    scene.add_point_cloud(
        "/program/nominal", points=nominal_m[ok], colors=colours.PROGRAM_NOMINAL,
        point_size=0.02, point_shape="circle", precision="float32",
    )  # fmt: skip
    reg.add("/program/nominal", "point_cloud", int(ok.sum()), **extra)
    scene.add_point_cloud(
        "/program/compensated", points=compensated_m, colors=rgb,
        point_size=0.02, point_shape="square", precision="float32",
    )  # fmt: skip
    reg.add(
        "/program/compensated", "point_cloud", len(compensated_m),
        max_mm=pts.max_correction_mm, mean_mm=pts.mean_correction_mm, **extra,
    )  # fmt: skip
    if len(compensated_m):
        tips = nominal_m[ok] + (compensated_m - nominal_m[ok]) * np.float32(scale)
        segments = np.stack([nominal_m[ok], tips], axis=1).astype(np.float32)
        scene.add_line_segments(
            "/program/corrections", points=segments,
            colors=np.repeat(rgb[:, None], 2, axis=1), thickness=0.004,
        )  # fmt: skip
        reg.add("/program/corrections", "line_segments", len(segments), scale=scale)
    if (~ok).any():
        scene.add_point_cloud(
            "/program/unreachable", points=nominal_m[~ok], colors=colours.PROGRAM_UNREACHABLE,
            point_size=0.026, point_shape="sparkle", precision="float32",
        )  # fmt: skip
        reg.add("/program/unreachable", "point_cloud", int((~ok).sum()), **extra)
    text = label(data)
    top = nominal_m.max(0) if len(nominal_m) else np.zeros(3, dtype=np.float32)
    at = np.array([nominal_m[:, 0].mean(), nominal_m[:, 1].mean(), top[2] + 0.05])
    scene.add_label("/program/label", text, position=at, anchor="bottom-center")
    reg.add("/program/label", "label", text=text, position_m=at.tolist())
