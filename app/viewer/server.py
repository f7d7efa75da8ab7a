"""The viewer: one viser server per app process, started on first use, stopped at shutdown.

The scene is shared by every connected browser (viser's server-level scene): the GUI's robot
and session pickers, the configuration slider and the error-vector scale change it for all.
Scene updates hold one lock (viser callbacks run on its thread pool, requests on ours).
"""

from __future__ import annotations

import threading
from typing import Any

from app.db import Database
from app.viewer import data, draw

NONE = "(none)"


def _id_of(option: str) -> int | None:
    head = option.split(":", 1)[0]
    return int(head) if head.isdigit() else None


class Viewer:
    def __init__(self, database: Database, *, port: int, host: str = "127.0.0.1") -> None:
        self._database, self._host, self._wanted_port = database, host, port
        self._server: Any = None
        self._start_lock = threading.Lock()
        self._lock = threading.RLock()  # every scene and GUI update
        self._syncing = False  # set while we assign GUI values ourselves
        self.registry = draw.Registry()
        self.robot_id: int | None = None
        self.session_id: int | None = None
        self.config_index = 0
        self.vector_scale = 100.0
        self.error_top_mm = 0.0
        self._data: data.SceneData | None = None
        self._gui: dict[str, Any] = {}

    @property
    def port(self) -> int | None:
        return int(self._server.get_port()) if self._server is not None else None

    def ensure_started(self) -> int:
        """Start the viser server (once) and draw the default scene; return its port."""
        with self._start_lock:
            if self._server is None:
                import viser

                server = viser.ViserServer(
                    host=self._host, port=self._wanted_port, label="MultiCal", verbose=False
                )
                server.scene.set_up_direction("+z")
                # a TX90 cell spans about 1.5 m: look at the workspace from front-right
                server.initial_camera.position = (1.6, -1.5, 1.2)
                server.initial_camera.look_at = (0.35, 0.0, 0.35)
                self._server = server
                self._build_gui()
                self.select(None, None)
        port = self.port
        assert port is not None
        return port

    def stop(self) -> None:
        with self._start_lock:
            if self._server is not None:
                self._server.stop()
                self._server = None

    # --- GUI ---------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self._server.gui
        g = self._gui
        g["robot"] = gui.add_dropdown("Robot", (NONE,), hint="the robot shown")
        g["session"] = gui.add_dropdown("Session", (NONE,), hint="its measurement session")
        g["config"] = gui.add_slider(
            "Configuration", min=0, max=1, step=1, initial_value=0,
            hint="which reading's joint configuration the robot is drawn at",
        )  # fmt: skip
        g["scale"] = gui.add_number(
            "Error vector scale (x)", initial_value=self.vector_scale, min=1.0, max=10000.0,
            step=1.0, hint="error vectors drawn this many times their length",
        )  # fmt: skip
        g["legend"] = gui.add_markdown("")

        @g["robot"].on_update
        def _(_: Any) -> None:
            if not self._syncing:
                self.select(_id_of(g["robot"].value), None)

        @g["session"].on_update
        def _(_: Any) -> None:
            if not self._syncing:
                self.select(self.robot_id, _id_of(g["session"].value))

        @g["config"].on_update
        def _(_: Any) -> None:
            if not self._syncing:
                self.show_configuration(int(g["config"].value))

        @g["scale"].on_update
        def _(_: Any) -> None:
            if not self._syncing:
                self.set_vector_scale(float(g["scale"].value))

    def _sync_gui(self, robots: list[data.Choice], sessions: list[data.Choice]) -> None:
        g = self._gui
        self._syncing = True
        try:
            robot_opts = [c.label for c in robots] or [NONE]
            g["robot"].options = robot_opts
            g["robot"].value = next((c.label for c in robots if c.id == self.robot_id), NONE)
            session_opts = [c.label for c in sessions] or [NONE]
            g["session"].options = session_opts
            g["session"].value = next(
                (c.label for c in sessions if c.id == self.session_id), session_opts[0]
            )
            n = len(self._data.joints_rad) if self._data is not None else 0
            g["config"].max = max(n - 1, 1)
            g["config"].value = min(self.config_index, max(n - 1, 0))
            g["legend"].content = self._legend()
        finally:
            self._syncing = False

    def _legend(self) -> str:
        d = self._data
        if d is None:
            return "No robot yet."
        top = self.error_top_mm
        model = "calibrated (active version)" if d.calibrated else "nominal (no active version)"
        return (
            "**Point clouds** (TCP, base frame): "
            "<span style='color:#1e6ee6'>measured</span> (W mapped by T_base_W), "
            "<span style='color:#969696'>nominal</span>, "
            "<span style='color:#28aa5a'>calibrated</span>; "
            f"robot drawn with the {model} model.\n\n"
            f"**Error map** ({d.error_source}, {len(d.error_points_mm)} points): "
            f"<span style='color:#28aa3c'>0 mm</span> → "
            f"<span style='color:#f0c81e'>{top / 2:.3f} mm</span> → "
            f"<span style='color:#d22828'>≥ {top:.3f} mm</span>; "
            f"vectors x{self.vector_scale:g}. Scene units: metres."
        )

    # --- scene -------------------------------------------------------------------------

    def select(self, robot_id: int | None, session_id: int | None) -> None:
        """Show a robot and one of its sessions (None: the current robot, or the first; the
        latest calibration session)."""
        if self._server is None:
            return
        with self._lock, self._database.session(write=False) as db:
            robots = data.robot_choices(db)
            ids = [c.id for c in robots]
            if robot_id not in ids:
                robot_id = self.robot_id if self.robot_id in ids else (ids[0] if ids else None)
            sessions = data.session_choices(db, robot_id) if robot_id is not None else []
            if session_id not in [c.id for c in sessions]:
                session_id = data.default_session(db, robot_id) if robot_id is not None else None
            changed = (robot_id, session_id) != (self.robot_id, self.session_id)
            scene = data.load(db, robot_id, session_id) if robot_id is not None else None
            self.robot_id, self.session_id, self._data = robot_id, session_id, scene
            if changed:
                self.config_index = 0
            self._redraw()
            self._sync_gui(robots, sessions)

    def refresh(self) -> None:
        """Re-read the current selection (new sessions, a newly activated version)."""
        self.select(self.robot_id, self.session_id)

    def _redraw(self) -> None:
        scene = self._server.scene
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
        self.error_top_mm = draw.error_map(scene, self.registry, d, self.vector_scale)

    def _index(self) -> int:
        n = len(self._data.joints_rad) if self._data is not None else 0
        return min(max(self.config_index, 0), max(n - 1, 0))

    def show_configuration(self, index: int) -> None:
        with self._lock:
            self.config_index = index
            if self._data is not None and self._server is not None:
                draw.robot(self._server.scene, self.registry, self._data, self._index())

    def set_vector_scale(self, scale: float) -> None:
        with self._lock:
            self.vector_scale = scale
            if self._data is not None and self._server is not None:
                self.error_top_mm = draw.error_map(
                    self._server.scene, self.registry, self._data, scale
                )
                self._gui["legend"].content = self._legend()

    def summary(self) -> dict[str, Any]:
        """What the scene holds: for GET /api/v1/viewer/scene."""
        with self._lock:
            d = self._data
            return {
                "running": self._server is not None,
                "robot_id": self.robot_id,
                "session_id": self.session_id,
                "calibrated": bool(d.calibrated) if d is not None else False,
                "configuration_index": self._index(),
                "n_configurations": len(d.joints_rad) if d is not None else 0,
                "error_vector_scale": self.vector_scale,
                "error_scale_top_mm": self.error_top_mm,
                "error_source": d.error_source if d is not None else None,
                "nodes": sorted(self.registry.nodes.values(), key=lambda n: n["name"]),
            }
