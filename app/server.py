"""The browser lab: a viser page that draws what a Controller publishes and sends it the controls.

    ctrl = Controller(Config.from_toml("presets/classroom.toml"))
    lab = LabServer(ctrl, host="127.0.0.1", port=8080)   # lab.url
    ...
    lab.close(); ctrl.close()

Drawing runs on the controller's subscriber thread for this server (one per server, not per tab:
viser sends each tab its own copy, and a slow or closed tab never slows the simulation). Each
snapshot updates the point cloud (app/drawing.SceneView: positions when the frame is new, colours
when the colouring or labels changed), the impeller's rotation, the status text and (when it grew)
the % mixed chart inside one `server.atomic()`; the port, classroom mode, the gate and the view
buttons are app/page.Page's. GUI callbacks only call the controller; nothing
here touches Taichi. All tabs share one GUI state (viser's server-level GUI), so they all show
the same sliders and the same simulation.
"""
from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import viser.uplot

from mixerlab.lab import COLOURINGS, Classroom, Controller, MixingCurve, RebuildBudget, Snapshot, controls

from .drawing import SceneView, chart_data
from .page import DEFAULT_PORT, Page  # noqa: F401 - DEFAULT_PORT: offered here as it always was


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


class LabServer(Page):
    """The viser page of one Controller (host, port, verbose, classroom: as app.page.Page)."""

    def __init__(self, controller: Controller, host: str = "127.0.0.1", port: int | None = None,
                 presets: dict[str, Path] | None = None, verbose: bool = False,
                 classroom: Classroom | None = None):
        super().__init__(host, port, verbose, classroom)
        self.ctrl = controller
        self.presets = dict(presets or controller.presets)
        self._lock = threading.Lock()
        self.view = SceneView(self.server.scene)
        self._shell = None               # the shell drawn (the view buttons frame it)
        self._curve_len = -1
        self._phase = None
        self.drawn = 0                   # snapshots drawn (benchmarks count them)
        self.draw_times: list[float] = []  # wall seconds of the last draws
        self.last_drawn: Snapshot | None = None
        self.drawn_angle: float | None = None  # the impeller angle [rad] last sent to the page
        self.rebuilds = RebuildBudget(self.classroom.rebuilds_per_minute)
        self._build_gui()
        self._sub = controller.subscribe(self._draw)

    @property
    def _impeller(self):
        """The drawn impeller's handle (None without one)."""
        return self.view.impeller

    def view_box(self) -> tuple[float, float, float]:
        shell = self._shell
        return (0.0, shell.radius, shell.height) if shell is not None else (0.0, 0.05, 0.05)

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
        self._view_buttons()
        self.plot = gui.add_uplot(
            data=chart_data(MixingCurve(np.zeros(0), np.zeros(0), np.zeros(0))),
            series=(viser.uplot.Series(label="revolutions"),
                    viser.uplot.Series(label="quadrants %", stroke="#e63946", width=2),
                    viser.uplot.Series(label="annuli %", stroke="#457b9d", width=2)),
            scales={"x": viser.uplot.Scale(time=False, auto=True), "y": viser.uplot.Scale(auto=False, range=(0.0, 110.0))},
            title="% mixed vs revolutions since recolour", aspect=1.6)
        self._classroom_note()
        self.status_md = gui.add_markdown("starting…")

        self._wire(self.impeller_dd, "impeller", lambda v: controls.check_choice("impeller", v, ctrl.impellers),
                   ctrl.set_impeller)
        self._wire(self.rpm_slider, "rpm", lambda v: controls.check_rpm(v, ctrl.config, ctrl.dt_fraction),
                   ctrl.set_rpm)
        self._wire(self.colouring_dd, "colouring", controls.check_colouring, ctrl.set_colouring)
        self._wire(self.pause_btn, "Pause", None, lambda _: ctrl.pause())
        self._wire(self.resume_btn, "Resume", None, lambda _: ctrl.resume())
        self._wire(self.step_btn, "Step once", None, lambda _: ctrl.step_once())
        self._wire(self.reset_btn, "Reset", None, lambda _: ctrl.reset())
        self._wire(self.recolour_btn, "Recolour", None, lambda _: ctrl.recolour())
        self._wire(self.preset_dd, "preset", lambda v: controls.check_choice("preset", v, self.presets), None)
        self._wire(self.count_num, "particles", controls.check_count, None)
        self._wire(self.rebuild_btn, "Rebuild", lambda _: self.rebuilds.take(),
                   lambda _: ctrl.rebuild(preset=self.preset_dd.value, count=self.count_num.value))
        self._wire(self.quality_slider, "dt/t_c", lambda v: controls.check_quality(v, ctrl.config, ctrl.rpm),
                   ctrl.set_quality)

    # ----- drawing (the controller's subscriber thread) -------------------------------------
    def _draw(self, snap: Snapshot) -> None:
        start = time.perf_counter()
        st = snap.status
        frame = snap.frame
        colouring = st["colouring"]
        with self._lock, self.server.atomic():
            if self.view.draw(snap, colouring):
                self._shell = snap.shell
                if snap.shell is not None:
                    self._set_initial_camera()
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
        super().close()
