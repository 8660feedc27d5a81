"""The browser lab: a viser page that draws what a Controller publishes and sends it the controls.

    ctrl = Controller(Config.from_toml("presets/classroom.toml"))
    lab = LabServer(ctrl, host="127.0.0.1", port=8080)   # lab.url
    ...
    lab.close(); ctrl.close()

Drawing runs on the controller's subscriber thread for this server (one per server, not per tab:
viser sends each tab its own copy, and a slow or closed tab never slows the simulation). Each
snapshot updates the point cloud, the impeller's rotation, the status text and (when it grew)
the % mixed chart inside one `server.atomic()`. GUI callbacks only call the controller; nothing
here touches Taichi. All tabs share one GUI state (viser's server-level GUI), so they all show
the same sliders and the same simulation.
"""
from __future__ import annotations

import asyncio
import errno
import logging
import math
import socket
import threading
import time
from pathlib import Path

import numpy as np
import viser
import viser.uplot

from mixerlab.lab import COLOURINGS, Classroom, ConfigError, Controller, MixingCurve, RebuildBudget, Snapshot, controls

from .gate import ClientGate
from .meshes import floor_mesh, impeller_mesh, quaternion_z, shell_mesh

# colour classes 0..3 (and grey for -1, not coloured yet)
QUADRANT_COLOURS = np.array([[230, 57, 70], [252, 191, 73], [42, 157, 143], [69, 123, 157]], np.uint8)
ANNULUS_COLOURS = np.array([[255, 214, 10], [247, 127, 0], [214, 40, 40], [106, 4, 15]], np.uint8)
UNCOLOURED = np.array([160, 160, 160], np.uint8)
LAYER_COLOURS = np.array([[68, 1, 84], [49, 104, 142], [53, 183, 121], [253, 231, 37]], np.uint8)  # viridis, bottom up
PALETTES = {"quadrants": QUADRANT_COLOURS, "annuli": ANNULUS_COLOURS, "layers": LAYER_COLOURS}
COLOURING_LABELS = {"quadrants": "quadrant", "annuli": "annulus", "layers": "height layer"}
DEFAULT_PORT = 8080
log = logging.getLogger(__name__)


def colours_for(snap: Snapshot, colouring: str) -> np.ndarray:
    """(N, 3) uint8 particle colours of a snapshot by the labels of a colouring (quadrant, annulus
    or height layer, all fixed at the last recolour); grey before the first recolour."""
    labels = snap.labels[colouring]
    palette = PALETTES[colouring]
    out = np.empty((len(labels), 3), np.uint8)
    ok = labels >= 0
    out[ok] = palette[labels[ok] % len(palette)]
    out[~ok] = UNCOLOURED
    return out


def chart_data(curve: MixingCurve) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The % mixed chart's (revolutions, quadrants, annuli), never empty: viser's uPlot component
    keeps the x range relative to the data's (min, max), (inf, -inf) for empty arrays, after which
    its x scale stays NaN for good (no line, no ticks). An empty curve is one point (0, NaN, NaN)."""
    if len(curve.revolutions) == 0:
        return np.zeros(1), np.full(1, np.nan), np.full(1, np.nan)
    return curve.revolutions, np.nan_to_num(curve.quadrants, nan=0.0), np.nan_to_num(curve.annuli, nan=0.0)


def _in_use(host: str, port: int) -> ConfigError:
    return ConfigError(f"port {port} on {host} is in use: choose another port, or give none to take the next "
                       f"free one from {DEFAULT_PORT}")


def _check_port(host: str, port: int) -> None:
    """Refuse (ConfigError) a port outside 1..65535, or one that cannot be listened on now."""
    if not (isinstance(port, int) and 1 <= port <= 65535):
        raise ConfigError(f"port {port!r}: must be a whole number in 1..65535")
    try:
        family = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][0]
        socket.create_server((host, port), family=family).close()  # SO_REUSEADDR, as viser's server
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise _in_use(host, port) from None
        raise ConfigError(f"cannot listen on {host} port {port}: {exc.strerror or exc}") from None


def _fmt(value: float, digits: int = 3) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}g}"


def status_markdown(st: dict) -> str:
    """The status panel's text."""
    phase = st["phase"]
    head = {"building": "**Rebuilding…** (building the scene)", "settling": "**Rebuilding…** (settling the bed)",
            "running": "**Running**", "paused": "**Paused**", "error": "**Stopped by the stability guard**",
            "stopped": "**Stopped**"}.get(phase, phase)
    lines = [
        f"{head} · {st['preset']} · {st['n']} particles · {st['impeller']} at {st['rpm']:.0f} rpm",
        "",
        f"simulated time **{st['t']:.3f} s** · revolutions **{st['revolutions']:.2f}**",
        f"steps/s **{st['steps_per_s']:.0f}** · real-time factor **{st['realtime_factor']:.3f}**"
        f" · frames/s {st['publish_fps']:.1f}",
        f"max overlap/d **{100 * st['max_overlap']:.2f} %** · kinetic energy **{st['kinetic_energy_J']:.3g} J**",
        f"% mixed since recolour ({st['revolutions_since_recolour']:.2f} rev): quadrants "
        f"**{_fmt(st['percent_mixed_quadrants'])}** · annuli **{_fmt(st['percent_mixed_annuli'])}**"
        f" · torque **{_fmt(1e3 * st['impeller_torque_Nm'])} mN m**",
        f"dt = {1e6 * st['dt']:.2f} µs = {st['dt_fraction']:.3g} t_c",
    ]
    if st.get("warning"):
        lines += ["", f"⚠ **{st['warning']}**"]
    return "  \n".join(lines)


class LabServer:
    """The viser page of one Controller. host defaults to 127.0.0.1 (this machine only); port
    None is 8080 or the next free port after it, a port given must be free (else ConfigError).
    classroom: the teacher token and the room's limits (lab.classroom); without a token every
    client moves the controls, with one only the teacher's page does."""

    def __init__(self, controller: Controller, host: str = "127.0.0.1", port: int | None = None,
                 presets: dict[str, Path] | None = None, verbose: bool = False,
                 classroom: Classroom | None = None):
        if port is not None:
            _check_port(host, port)
        self.ctrl = controller
        self.presets = dict(presets or controller.presets)
        self.server = viser.ViserServer(host=host, port=DEFAULT_PORT if port is None else port, verbose=verbose)
        if port is not None and self.server.get_port() != port:  # taken since _check_port: viser moved on
            self.server.stop()
            raise _in_use(host, port)
        self.server.scene.set_up_direction("+z")
        self._lock = threading.Lock()
        self._cloud = None
        self._impeller = None
        self._shell = None
        self._floor = None
        self._geometry_id = None
        self._n = None
        self._colour_key = None
        self._curve_len = -1
        self._phase = None
        self._point_size = None
        self.drawn = 0                   # snapshots drawn (benchmarks count them)
        self.draw_times: list[float] = []  # wall seconds of the last draws
        self.last_drawn: Snapshot | None = None
        self.drawn_angle: float | None = None  # the impeller angle [rad] last sent to the page
        self.classroom = classroom or Classroom()
        self.rebuilds = RebuildBudget(self.classroom.rebuilds_per_minute)
        self.gate = ClientGate(self.server, may_control=self.is_teacher)
        self.server.on_client_connect(self._admit)
        self._build_gui()
        self._sub = controller.subscribe(self._draw)

    def _connection(self, client_id: int):
        return self.server._websock_server._live_connections.get(client_id)  # viser 1.1 (pinned <1.2)

    def is_teacher(self, client_id: int) -> bool:
        """Whether a client may move the controls: every client without a token, else the one whose
        websocket path carries it."""
        connection = self._connection(client_id)
        return self.classroom.is_teacher_path(connection.request.path if connection is not None else None)

    def _admit(self, client) -> None:
        """Close the connection of a client past classroom.max_clients."""
        if len(self.server.get_clients()) <= self.classroom.max_clients:
            return
        connection = self._connection(client.client_id)
        log.warning("refused client %s: the lab has its %s clients", client.client_id, self.classroom.max_clients)
        if connection is not None:
            asyncio.run_coroutine_threadsafe(
                connection.close(1008, f"the lab is full ({self.classroom.max_clients} pages)"), self.server._event_loop)

    @property
    def url(self) -> str:
        host = self.server.get_host()
        shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
        return f"http://{shown}:{self.server.get_port()}"

    # ----- GUI -----------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui, ctrl, cfg = self.server.gui, self.ctrl, self.ctrl.config
        gui.configure_theme(control_width="large")
        with gui.add_folder("Mixer"):
            self.impeller_dd = gui.add_dropdown("Impeller", ctrl.impellers, initial_value=ctrl.impeller)
            self.rpm_slider = gui.add_slider("Speed (rpm)", min=controls.RPM_RANGE[0], max=controls.RPM_RANGE[1],
                                             step=1, initial_value=round(ctrl.rpm))
            self.colouring_dd = gui.add_dropdown("Colouring", COLOURINGS, initial_value=ctrl.colouring)
        with gui.add_folder("Run"):
            self.pause_btn = gui.add_button("Pause")
            self.resume_btn = gui.add_button("Resume")
            self.step_btn = gui.add_button("Step once")
            self.reset_btn = gui.add_button("Reset to settled bed")
            self.recolour_btn = gui.add_button("Recolour now")
        with gui.add_folder("Scene"):
            names = list(self.presets) or [cfg.name]
            current = cfg.name if cfg.name in names else names[0]
            self.preset_dd = gui.add_dropdown("Preset", names, initial_value=current)
            self.count_num = gui.add_number("Particles (0 = preset)", initial_value=0, min=0, max=controls.MAX_COUNT,
                                            step=100)
            self.rebuild_btn = gui.add_button("Rebuild")
            self.quality_slider = gui.add_slider("Time step dt/t_c", min=controls.QUALITY_RANGE[0],
                                                 max=controls.QUALITY_RANGE[1],
                                                 step=0.005, initial_value=round(ctrl.dt_fraction, 3))
        with gui.add_folder("View"):
            self.top_btn = gui.add_button("Top view")
            self.side_btn = gui.add_button("Side view")
        self.plot = gui.add_uplot(
            data=chart_data(MixingCurve(np.zeros(0), np.zeros(0), np.zeros(0))),
            series=(viser.uplot.Series(label="revolutions"),
                    viser.uplot.Series(label="quadrants %", stroke="#e63946", width=2),
                    viser.uplot.Series(label="annuli %", stroke="#457b9d", width=2)),
            scales={"x": viser.uplot.Scale(time=False, auto=True), "y": viser.uplot.Scale(auto=False, range=(0.0, 110.0))},
            title="% mixed vs revolutions since recolour", aspect=1.6)
        if self.classroom.token is not None:
            gui.add_markdown("**Classroom:** the teacher's page moves the controls. Yours shows the same mixer: "
                             "orbit it with the mouse, or use the view buttons.")
        self.status_md = gui.add_markdown("starting…")

        self._wire(self.impeller_dd, "impeller", lambda v: controls.check_choice("impeller", v, ctrl.impellers),
                   lambda: ctrl.set_impeller(self.impeller_dd.value))
        self._wire(self.rpm_slider, "rpm", lambda v: controls.check_rpm(v, ctrl.config, ctrl.dt_fraction),
                   lambda: ctrl.set_rpm(self.rpm_slider.value))
        self._wire(self.colouring_dd, "colouring", controls.check_colouring,
                   lambda: ctrl.set_colouring(self.colouring_dd.value))
        self._wire(self.pause_btn, "Pause", None, ctrl.pause)
        self._wire(self.resume_btn, "Resume", None, ctrl.resume)
        self._wire(self.step_btn, "Step once", None, ctrl.step_once)
        self._wire(self.reset_btn, "Reset", None, ctrl.reset)
        self._wire(self.recolour_btn, "Recolour", None, ctrl.recolour)
        self._wire(self.preset_dd, "preset", lambda v: controls.check_choice("preset", v, self.presets), None)
        self._wire(self.count_num, "particles", controls.check_count, None)
        self._wire(self.rebuild_btn, "Rebuild", lambda _: self.rebuilds.take(),
                   lambda: ctrl.rebuild(preset=self.preset_dd.value, count=self.count_num.value))
        self._wire(self.quality_slider, "dt/t_c", lambda v: controls.check_quality(v, ctrl.config, ctrl.rpm),
                   lambda: ctrl.set_quality(self.quality_slider.value))
        self._wire(self.top_btn, "Top view", None, None, camera=True)
        self._wire(self.side_btn, "Side view", None, None, camera=True)
        self.top_btn.on_click(lambda event: self._camera(event.client, top=True))
        self.side_btn.on_click(lambda event: self._camera(event.client, top=False))

    def _wire(self, handle, name: str, check, act, camera: bool = False) -> None:
        """Put handle behind the gate with check (a sent value's rule) and call act() on a change that
        passed it. act may still refuse (the scene changed since the gate looked): then that client
        is told, as by the gate."""
        self.gate.add(name, handle, check, public=camera)
        if act is None:
            return

        def on_change(event) -> None:
            try:
                act()
            except ValueError as exc:
                self.gate.refuse(event.client_id, str(exc), self.gate.controls[handle._impl.uuid])

        (handle.on_click if handle._impl.is_button else handle.on_update)(on_change)

    def _camera(self, client, top: bool) -> None:
        shell = self.last_drawn.shell if self.last_drawn is not None else None
        R = shell.radius if shell is not None else 0.05
        H = shell.height if shell is not None else 0.05
        if client is None:
            return
        with client.atomic():
            if top:
                client.camera.up_direction = (0.0, 1.0, 0.0)
                client.camera.position = (0.0, 0.0, 0.3 * H + 2.2 * R)
                client.camera.look_at = (0.0, 0.0, 0.0)
            else:
                client.camera.up_direction = (0.0, 0.0, 1.0)
                client.camera.position = (0.0, -2.6 * R, 0.3 * H)
                client.camera.look_at = (0.0, 0.0, 0.2 * H)

    # ----- drawing (the controller's subscriber thread) -------------------------------------
    def _set_scene(self, snap: Snapshot) -> None:
        scene = self.server.scene
        for handle in (self._shell, self._floor, self._impeller):
            if handle is not None:
                handle.remove()
        self._shell = self._floor = self._impeller = None
        if snap.shell is not None:
            R, H = snap.shell.radius, snap.shell.height
            self._shell = scene.add_mesh_simple("/mixer/shell", shell_mesh(snap.shell).vertices,
                                                shell_mesh(snap.shell).faces, color=(170, 190, 210),
                                                opacity=0.18, side="double", cast_shadow=False, receive_shadow=False)
            fm = floor_mesh(snap.shell)
            self._floor = scene.add_mesh_simple("/mixer/floor", fm.vertices, fm.faces, color=(120, 120, 130),
                                                opacity=0.5, cast_shadow=False, receive_shadow=False)
            self.server.initial_camera.position = (1.6 * R, -2.2 * R, 1.6 * H)
            self.server.initial_camera.look_at = (0.0, 0.0, 0.15 * H)
            self.server.initial_camera.near = 0.02 * R
        mesh = impeller_mesh(snap.impeller)
        if mesh is not None:
            self._impeller = scene.add_mesh_simple("/mixer/impeller", mesh.vertices, mesh.faces, color=(90, 90, 100),
                                                   wxyz=quaternion_z(snap.frame.impeller_angle), cast_shadow=False,
                                                   receive_shadow=False)
        self._geometry_id = snap.geometry_id

    def _draw(self, snap: Snapshot) -> None:
        start = time.perf_counter()
        st = snap.status
        frame = snap.frame
        colouring = st["colouring"]
        with self._lock, self.server.atomic():
            if snap.geometry_id != self._geometry_id:
                self._set_scene(snap)
            points = frame.x.astype(np.float32)
            colour_key = (colouring, id(snap.labels[colouring]))
            size = float(np.mean(frame.radius))
            if self._cloud is None or self._n != frame.n or self._point_size != size:
                if self._cloud is not None:
                    self._cloud.remove()
                self._cloud = self.server.scene.add_point_cloud(
                    "/particles", points, colours_for(snap, colouring), point_size=size,
                    point_shape="circle", point_shading="gradient", precision="float32")
                self._n, self._point_size, self._colour_key = frame.n, size, colour_key
            else:
                self._cloud.points = points
                if colour_key != self._colour_key:
                    self._cloud.colors = colours_for(snap, colouring)
                    self._colour_key = colour_key
            if self._impeller is not None:
                self._impeller.wxyz = quaternion_z(frame.impeller_angle)
            self.drawn_angle = frame.impeller_angle
            if len(snap.curve.revolutions) != self._curve_len:
                self.plot.data = chart_data(snap.curve)
                self._curve_len = len(snap.curve.revolutions)
            self.status_md.content = status_markdown(st)
            if st["phase"] != self._phase:
                busy = st["phase"] in ("building", "settling")
                self.rebuild_btn.disabled = busy
                self.rebuild_btn.label = "Rebuilding…" if busy else "Rebuild"
                self._phase = st["phase"]
            self.last_drawn = snap  # under the lock with drawn_angle: a reader holding it sees one snapshot's pair
        self.drawn += 1
        self.draw_times.append(time.perf_counter() - start)
        del self.draw_times[:-100]

    def close(self) -> None:
        """Stop drawing and stop the web server (the controller is the caller's to close)."""
        self._sub.close()
        self.server.stop()
