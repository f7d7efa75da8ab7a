"""One browser's 3D view: its own robot, session, configuration and vector scale, drawn on its
own client-scoped scene and GUI (viser's ``ClientHandle.scene`` / ``.gui``), so what one
browser picks never changes what another sees.

GUI callbacks run on viser's thread pool and refreshes on the viewer's watcher thread: every
scene and GUI update of one view holds that view's lock.

The camera frames the fixture and the measured points when the view opens and whenever the
robot or the session shown changes (never on a live redraw: a person may have moved it).
viser's "Software WebGL rendering detected" notice (a browser without a GPU, as many plant
PCs are) would sit over the scene until closed: the view hides it once it has drawn.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

from viser._messages import RemoveNotificationMessage  # viser 1.1.1: no public way

from app.db import Database
from app.viewer import colours, data, draw, program_draw, tracker_draw
from app.viewer.colours import hex_rgb

NONE = "(none)"
# the id viser's client gives its software-rendering notice (client/src/BrowserWarning.tsx)
SOFTWARE_WEBGL_NOTICE = "webgl-software-rendering"


@dataclass(frozen=True)
class Viewer:
    """Who is looking: the login user, the login-session cookie (re-checked while the view is
    open) and what the page asked to show (a robot, a session, a compensated program)."""

    user_id: int
    cookie: str
    robot_id: int | None
    session_id: int | None
    embedded: bool
    program_id: int | None = None


def _id_of(option: str) -> int | None:
    head = option.split(":", 1)[0]
    return int(head) if head.isdigit() else None


class ClientView:
    def __init__(self, client: Any, database: Database, who: Viewer) -> None:
        self.client, self.who, self._database = client, who, database
        self._lock = threading.RLock()
        self._syncing = False  # set while we assign GUI values ourselves
        self.registry = draw.Registry()
        self.robot_id: int | None = None
        self.session_id: int | None = None
        self.program_id: int | None = who.program_id
        self.pinned_session = who.session_id is not None  # else follow the newest
        self.config_index = 0
        self.vector_scale = 100.0
        self.stamp: tuple[object, ...] | None = None
        self._session_ids: dict[str, int] = {}
        self._framed: tuple[int | None, ...] | None = None  # what the camera framed
        self._data: data.SceneData | None = None
        self._gui: dict[str, Any] = {}
        self._build_gui()
        if who.embedded:  # the page around it has the room; the panel opens on a click
            client.gui.main_panel.minimize()
        self.select(who.robot_id, who.session_id)

    # --- GUI ---------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui, g = self.client.gui, self._gui
        g["robot"] = gui.add_dropdown("Robot", (NONE,), hint="the robot shown")
        g["session"] = gui.add_dropdown("Session", (NONE,), hint="its measurement session")
        g["program"] = gui.add_dropdown(
            "Program", (NONE,), hint="a compensated program whose targets to draw"
        )
        g["config"] = gui.add_slider(
            "Configuration", min=0, max=1, step=1, initial_value=0,
            hint="which reading's joint configuration the robot is drawn at",
        )  # fmt: skip
        g["scale"] = gui.add_number(
            "Error vector scale (x)", initial_value=self.vector_scale, min=1.0, max=10000.0,
            step=1.0, hint="error vectors drawn this many times their length",
        )  # fmt: skip
        g["legend"] = gui.add_markdown("")
        g["numbers"] = gui.add_markdown("")

        def on(name: str, action: Any) -> None:
            @g[name].on_update
            def _(_: Any) -> None:
                if not self._syncing:
                    action(g[name].value)

        on("robot", lambda v: self.select(_id_of(v), None))
        on("session", lambda v: self.pick_session(self._session_ids.get(v)))
        on("program", lambda v: self.pick_program(_id_of(v)))
        on("config", lambda v: self.show_configuration(int(v)))
        on("scale", lambda v: self.set_vector_scale(float(v)))

    def _sync_gui(
        self,
        robots: list[data.Choice],
        sessions: list[data.Choice],
        programs: list[data.Choice],
    ) -> None:
        g = self._gui
        self._syncing = True
        try:
            robot_opts = [c.label for c in robots] or [NONE]
            g["robot"].options = robot_opts
            g["robot"].value = next((c.label for c in robots if c.id == self.robot_id), NONE)
            self._session_ids = {c.label: c.id for c in sessions}
            session_opts = [c.label for c in sessions] or [NONE]
            g["session"].options = session_opts
            g["session"].value = next(
                (c.label for c in sessions if c.id == self.session_id), session_opts[0]
            )
            g["program"].options = [NONE, *(c.label for c in programs)]
            g["program"].value = next((c.label for c in programs if c.id == self.program_id), NONE)
            n = len(self._data.joints_rad) if self._data is not None else 0
            g["config"].max = max(n - 1, 1)
            g["config"].value = min(self.config_index, max(n - 1, 0))
            g["legend"].content = self.legend()
            g["numbers"].content = self.numbers_table()
        finally:
            self._syncing = False

    def legend(self) -> str:
        d = self._data
        if d is None:
            return "No robot yet."
        e, sc = d.errors, d.scale
        model = "calibrated (active version)" if d.calibrated else "nominal (no active version)"
        fixture = (
            "P1-P5: the fixture's mounting positions; home: where the device (red box) stays "
            "for checks."
            if len(d.fixture_W_mm)
            else "No fixture is recorded for this cell: none is drawn (add one on the Plant page)."
        )
        mount = f" **Mount next: P{d.next_position}** (yellow, 'next')." if d.next_position else ""
        bar = " ".join(f"<span style='color:{sc.hex(t)}'>&#9632;</span> {t:g}" for t in sc.ticks_mm)
        m = d.model_map
        grid = (
            f"**Error map** (the large dots): what the active version v{m.version} predicts the "
            f"nominal model gets wrong over the work volume, |TCP(v{m.version}) - TCP(nominal)| "
            f"at {len(m.error_mm)} configurations (joints 1-3 on a grid, the wrist upright), "
            f"median {m.median_mm:.3f} mm, max {m.max_mm:.3f} mm."
            if m is not None
            else "**Error map**: none without an active version (nothing calibrated to compare)."
        )
        device = (
            " The red vector at the device: its offset since the baseline, drawn "
            f"x{self.vector_scale:g}."
            if e.device_vector_mm is not None
            else ""
        )
        layers = ("both", "all three", "all four")[bool(d.program) + bool(d.tracker)]
        return (
            f"{self.program_legend()}{self.tracker_legend()}"
            "**Point clouds** (TCP, base frame; their colours are not on the error scale): "
            f"<span style='color:{hex_rgb(draw.COLOR_MEASURED)}'>measured</span> (diamonds, "
            f"W mapped by T_base_W), <span style='color:{hex_rgb(draw.COLOR_NOMINAL)}'>"
            f"nominal</span> (circles), <span style='color:{hex_rgb(draw.COLOR_CALIBRATED)}'>"
            "calibrated</span> (squares); "
            f"robot drawn with the {model} model. {fixture}"
            f"{mount}\n\n"
            f"{grid}\n\n"
            f"**Measured errors** (the small dots and vectors): {e.quantity}; "
            f"{len(e.error_mm)} points, vectors drawn x{self.vector_scale:g}.{device}\n\n"
            f"**Colour scale, mm** ({layers}): {bar} mm; "
            "the robot's warning level "
            f"{sc.warning_mm:.3f} mm and alarm level {sc.alarm_mm:.3f} mm are marked on the "
            "bar. Times in UTC. Scene units: metres."
        )

    def program_legend(self) -> str:
        """The program's paragraph of the legend (empty: none picked)."""
        d = self._data
        if d is None or (d.program is None and d.program_problem is None):
            return ""
        if d.program is None:
            return f"**Program**: {d.program_problem}\n\n"
        p, pts = d.program, d.program.points
        top, mean = pts.max_correction_mm, pts.mean_correction_mm
        numbers = (
            f"max {top:.3f} mm, mean {mean:.3f} mm"
            if top is not None and mean is not None
            else "no reachable target"
        )
        return (
            f"**Program {p.name}** ({p.kind}, made for v{p.version}): {len(pts.reachable)} "
            "targets, base frame. <span style='color:"
            f"{hex_rgb(colours.PROGRAM_NOMINAL)}'>nominal</span> (brown circles: where the "
            "program meant to go), compensated (squares: what it now commands) and the line "
            f"from one along the correction, drawn x{self.vector_scale:g}, coloured by the "
            f"**correction, mm** (|compensated - nominal| of the position): {numbers}; "
            f"{pts.n_unreachable} unreachable (<span style='color:"
            f"{hex_rgb(colours.PROGRAM_UNREACHABLE)}'>red stars</span> at their nominal "
            "point). The robot page's programs panel has the same numbers.\n\n"
        )

    def tracker_legend(self) -> str:
        """The uploaded session's paragraph of the legend (empty: none shown)."""
        d = self._data
        if d is None or (d.tracker is None and d.tracker_problem is None):
            return ""
        if d.tracker is None:
            return f"**Uploaded session**: {d.tracker_problem}\n\n"
        t = d.tracker
        if t.kind == "constraints":
            return (
                f"**Point-constraint session {t.session_id}** ({len(t.held_out)} readings, "
                f"base frame), model: {t.model}. {t.n_calibration} calibration readings "
                "(circles, at the model's predicted ball centre: the model was identified on "
                f"them) and {t.n_held_out} held-out readings (larger diamonds: every 4th of "
                "each placement's socket, the validation), each with its residual vector to "
                f"its fitted socket (dark squares) drawn x{self.vector_scale:g}, coloured by "
                "the **residual, mm** (the ball's distance from its socket). The session "
                "page's held-out numbers are in the table.\n\n"
            )
        return (
            f"**Tracker session {t.session_id}** ({len(t.held_out)} points, base frame: the "
            "instrument-frame points mapped by the identified instrument frame), model: "
            f"{t.model}. {t.n_calibration} calibration points (circles: the model was "
            f"identified on them) and {t.n_held_out} held-out points (larger diamonds: every "
            "4th, the validation), each with its residual vector (measured - model "
            f"prediction) drawn x{self.vector_scale:g}, coloured by the **residual, mm**. The "
            "session page's held-out numbers are in the table.\n\n"
        )

    def numbers(self) -> list[tuple[str, float | None]]:
        """The table beside the legend: the page's own numbers for what the view shows (mm)."""
        d = self._data
        if d is None:
            return []
        rows: list[tuple[str, float | None]] = list(d.errors.numbers)
        if len(d.errors.error_mm):
            rows.append(("measured points drawn: max", float(d.errors.error_mm.max())))
        if d.model_map is not None:
            m = d.model_map
            rows.append((f"error map v{m.version} vs nominal: median", m.median_mm))
            rows.append((f"error map v{m.version} vs nominal: max", m.max_mm))
        if d.program is not None:
            pts = d.program.points
            rows.append((f"program {d.program.name}: correction max", pts.max_correction_mm))
            rows.append((f"program {d.program.name}: correction mean", pts.mean_correction_mm))
        if d.tracker is not None:
            t = d.tracker
            which = f"v{t.version}" if t.version is not None else "nominal"
            kind, cal = (
                ("point constraints", "calibration readings")
                if t.kind == "constraints"
                else ("tracker", "tracker calibration points")
            )
            rows.append((f"{kind} held out, {which}: mean", t.held_out_mean_mm))
            rows.append((f"{kind} held out, {which}: max", t.held_out_max_mm))
            rows.append((f"{cal}, {which}: mean", t.calibration_mean_mm))
            rows.append((f"{cal}, {which}: max", t.calibration_max_mm))
        return rows

    def numbers_table(self) -> str:
        rows = self.numbers()
        if not rows:
            return ""
        body = "\n".join(f"| {label} | {'-' if v is None else f'{v:.3f}'} |" for label, v in rows)
        return f"| what | mm |\n|---|---:|\n{body}"

    # --- scene -------------------------------------------------------------------------

    def select(self, robot_id: int | None, session_id: int | None) -> None:
        """Show a robot and one of its sessions (None: the current robot, or the first; its
        newest session with readings)."""
        with self._lock, self._database.session(write=False) as db:
            robots = data.robot_choices(db)
            ids = [c.id for c in robots]
            if robot_id not in ids:
                robot_id = self.robot_id if self.robot_id in ids else (ids[0] if ids else None)
            sessions = data.session_choices(db, robot_id) if robot_id is not None else []
            if session_id not in [c.id for c in sessions]:
                session_id = data.default_session(db, robot_id) if robot_id is not None else None
            programs = data.program_choices(db, robot_id) if robot_id is not None else []
            program_id = self.program_id if self.program_id in [c.id for c in programs] else None
            if (robot_id, session_id) != (self.robot_id, self.session_id):
                self.config_index = 0
            scene = (
                data.load(db, robot_id, session_id, program_id) if robot_id is not None else None
            )
            self.stamp = (
                data.stamp(db, robot_id, session_id, program_id) if robot_id is not None else None
            )
            self.robot_id, self.session_id, self._data = robot_id, session_id, scene
            self.program_id = program_id
            self._redraw()
            self._sync_gui(robots, sessions, programs)
            if scene is not None and self._framed != (robot_id, session_id, program_id):
                self._frame_camera(scene)
                self._framed = (robot_id, session_id, program_id)
            self._hide_software_notice()

    def _frame_camera(self, scene: data.SceneData) -> None:
        """Look at the fixture and the measured points (``SceneData.camera``)."""
        camera = self.client.camera
        camera.position = scene.camera.position_m
        camera.look_at = scene.camera.look_at_m

    def _hide_software_notice(self) -> None:
        self.client._websock_connection.queue_message(
            RemoveNotificationMessage(SOFTWARE_WEBGL_NOTICE)
        )

    def pick_session(self, session_id: int | None) -> None:
        self.pinned_session = session_id is not None
        self.select(self.robot_id, session_id)

    def pick_program(self, program_id: int | None) -> None:
        self.program_id = program_id
        self.select(self.robot_id, self.session_id)

    def refresh_if_changed(self) -> bool:
        """Redraw when the data behind the view changed (readings arrived, a version was
        activated, a recalibration moved on); follow the newest session unless one was picked.
        True if it redrew."""
        if self.robot_id is None:
            return False
        with self._lock:
            with self._database.session(write=False) as db:
                now = data.stamp(db, self.robot_id, self.session_id, self.program_id)
            if now == self.stamp:
                return False
            self.select(self.robot_id, self.session_id if self.pinned_session else None)
            return True

    def _redraw(self) -> None:
        scene = self.client.scene
        scene.reset()
        self.registry = draw.Registry()
        scene.add_grid("/grid", width=2.0, height=2.0, cell_size=0.1, position=(0.0, 0.0, 0.0))
        self.registry.add("/grid", "grid")
        d = self._data
        if d is None:
            return
        draw.fixture(scene, self.registry, d)
        draw.robot(scene, self.registry, d, self._index())
        draw.clouds(scene, self.registry, d)
        draw.model_map(scene, self.registry, d)
        draw.error_map(scene, self.registry, d, self.vector_scale)
        program_draw.program(scene, self.registry, d, self.vector_scale)
        tracker_draw.tracker(scene, self.registry, d, self.vector_scale)
        draw.legend(scene, self.registry, d)

    def _index(self) -> int:
        n = len(self._data.joints_rad) if self._data is not None else 0
        return min(max(self.config_index, 0), max(n - 1, 0))

    def show_configuration(self, index: int) -> None:
        with self._lock:
            self.config_index = index
            if self._data is not None:
                draw.robot(self.client.scene, self.registry, self._data, self._index())

    def set_vector_scale(self, scale: float) -> None:
        with self._lock:
            self.vector_scale = scale
            if self._data is not None:
                draw.error_map(self.client.scene, self.registry, self._data, scale)
                program_draw.program(self.client.scene, self.registry, self._data, scale)
                tracker_draw.tracker(self.client.scene, self.registry, self._data, scale)
                self._gui["legend"].content = self.legend()

    def summary(self) -> dict[str, Any]:
        """What this browser's scene holds (GET /api/v1/viewer/scene)."""
        with self._lock:
            d = self._data
            e = d.errors if d is not None else None
            return {
                "client_id": int(self.client.client_id),
                "user_id": self.who.user_id,
                "embedded": self.who.embedded,
                "robot_id": self.robot_id,
                "session_id": self.session_id,
                "calibrated": bool(d.calibrated) if d is not None else False,
                "configuration_index": self._index(),
                "n_configurations": len(d.joints_rad) if d is not None else 0,
                "error_vector_scale": self.vector_scale,
                "error_quantity": e.quantity if e is not None else None,
                "error_warning_mm": e.warning_mm if e is not None else None,
                "error_alarm_mm": e.alarm_mm if e is not None else None,
                "error_max_mm": float(e.error_mm.max())
                if e is not None and len(e.error_mm)
                else None,
                "error_map": None
                if d is None or d.model_map is None
                else {
                    "version_id": d.model_map.version_id,
                    "version": d.model_map.version,
                    "points": len(d.model_map.error_mm),
                    "median_mm": d.model_map.median_mm,
                    "max_mm": d.model_map.max_mm,
                },
                "colour_scale": None
                if d is None
                else {"max_mm": d.scale.max_mm, "ticks_mm": list(d.scale.ticks_mm)},
                "numbers": [{"what": k, "mm": v} for k, v in self.numbers()],
                "camera": None
                if d is None
                else {
                    "position_m": list(d.camera.position_m),
                    "look_at_m": list(d.camera.look_at_m),
                },
                "recalibration_id": d.recalibration_id if d is not None else None,
                "next_position": d.next_position if d is not None else None,
                "program": self._program_summary(),
                "tracker": self._tracker_summary(),
                "legend": self.legend(),
                "nodes": sorted(self.registry.nodes.values(), key=lambda n: n["name"]),
            }

    def _tracker_summary(self) -> dict[str, Any] | None:
        """The uploaded session shown (GET /api/v1/viewer/scene; ``kind``: tracker or
        constraints), None without one."""
        d = self._data
        if d is None or d.tracker is None:
            return (
                None if d is None or d.tracker_problem is None else {"problem": d.tracker_problem}
            )
        t = d.tracker
        return {
            "kind": t.kind,
            "session_id": t.session_id,
            "version_id": t.version_id,
            "version": t.version,
            "model": t.model,
            "n_calibration": t.n_calibration,
            "n_held_out": t.n_held_out,
            "held_out_mean_mm": t.held_out_mean_mm,
            "held_out_max_mm": t.held_out_max_mm,
            "calibration_mean_mm": t.calibration_mean_mm,
            "calibration_max_mm": t.calibration_max_mm,
            "label": tracker_draw.label(d),
        }

    def _program_summary(self) -> dict[str, Any] | None:
        """The program shown (GET /api/v1/viewer/scene), None without one."""
        d = self._data
        if d is None or d.program is None:
            return (
                None if d is None or d.program_problem is None else {"problem": d.program_problem}
            )
        p, pts = d.program, d.program.points
        return {
            "program_id": p.program_id,
            "name": p.name,
            "kind": p.kind,
            "version": p.version,
            "n_targets": len(pts.reachable),
            "n_unreachable": pts.n_unreachable,
            "max_correction_mm": pts.max_correction_mm,
            "mean_correction_mm": pts.mean_correction_mm,
            "label": program_draw.label(d),
        }
