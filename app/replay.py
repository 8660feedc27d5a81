"""The replay page: recorded run files played in the browser, one run or two side by side.

    replay = Replay(["runs/blade.h5", "runs/disc.h5"])
    page = ReplayServer(replay, port=8080)   # page.url
    ...
    page.close(); replay.close()

Draws what a lab.replay.Replay publishes, with the live page's pieces (app/page.Page: port,
classroom mode, the gate; app/drawing: SceneView, colours, the chart): each run's mixer (a second
one 2.4 shell radii along x), one % mixed chart with each run's quadrant and annulus curves up to
the clock, and the status. Play, Pause, speed, time and colouring sit behind the gate like the live
page's controls: every value a client sends is checked on the server (lab.replay.check_speed,
check_seek, controls.check_colouring) and, in classroom mode, only the teacher's page moves them.
The time slider follows the clock (set by the server, which calls no seek) and marks the recolour.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np
import viser.uplot

from mixerlab.lab import COLOURINGS, SPEED_RANGE, Classroom, MixingCurve, Replay, ReplayView, check_seek, check_speed, controls

from .drawing import SIDE_BY_SIDE_RADII, SceneView, chart_data
from .page import Page

# each run's series colours: (quadrants, annuli); the first as the live chart's, the second dashed
SERIES_COLOURS = (("#e63946", "#457b9d"), ("#f4a261", "#2a9d8f"))


def _fmt(value: float, digits: int = 3) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}g}"


def run_names(replay: Replay) -> list[str]:
    """How the page names each run: its impeller type when those differ, else its file's name."""
    types = [rec.impeller_type for rec in replay.recordings]
    return types if len(set(types)) == len(types) else [rec.path.stem for rec in replay.recordings]


def replay_markdown(view: ReplayView, names: list[str]) -> str:
    """The status panel's text: the clock, then each run at its frame (stage, recolour, % mixed)."""
    st = view.status
    head = {"playing": f"**Playing** at {st['speed']:.3g}x real time", "paused": "**Paused**",
            "ended": "**Ended** (Play starts again)"}[st["phase"]]
    lines = [f"{head} · simulated time **{st['t']:.3f} s** of {st['start_s']:.3f}..{st['end_s']:.3f} s"
             f" · colouring {st['colouring']}"]
    for name, snap in zip(names, view.scenes):
        s = snap.status
        recolour = (f"recolour at {s['recolour_s']:.3f} s" if math.isfinite(s["recolour_s"])
                    else "no recolour in this run")
        mixed = (f" · {s['revolutions_since_recolour']:.2f} rev since: % mixed quadrants "
                 f"**{_fmt(s['percent_mixed_quadrants'])}** · annuli **{_fmt(s['percent_mixed_annuli'])}**"
                 if math.isfinite(s["revolutions_since_recolour"]) else " · grey until the recolour")
        measuring = "" if s["curve_measured"] >= 1 else f" (curve {100 * s['curve_measured']:.0f} % measured)"
        lines += ["", f"**{name}** ({s['file']}, {s['preset']}): {s['n']} particles · {s['impeller']} at "
                      f"{s['rpm']:.0f} rpm · frame {s['frame'] + 1}/{s['frames']} at {s['t']:.3f} s · stage "
                      f"**{s['stage']}** · {recolour}{mixed}{measuring}"]
    return "  \n".join(lines)


class ReplayServer(Page):
    """The viser page of one Replay (host, port, verbose, classroom: as app.page.Page)."""

    def __init__(self, replay: Replay, host: str = "127.0.0.1", port: int | None = None, verbose: bool = False,
                 classroom: Classroom | None = None):
        super().__init__(host, port, verbose, classroom)
        self.replay = replay
        self.names = run_names(replay)
        self._radius = max(rec.shell.radius for rec in replay.recordings)
        self._height = max(rec.shell.height for rec in replay.recordings)
        self.views = [SceneView(self.server.scene, f"/run{k}", k * SIDE_BY_SIDE_RADII * self._radius)
                      for k in range(len(replay.recordings))]
        self._lock = threading.Lock()
        self._curve_lens: tuple[int, ...] | None = None
        self.drawn = 0                     # views drawn (benchmarks count them)
        self.draw_times: list[float] = []  # wall seconds of the last draws
        self.last_drawn: ReplayView | None = None
        self._build_gui()
        self._set_initial_camera()
        self._sub = replay.subscribe(self._draw)

    def view_box(self) -> tuple[float, float, float]:
        spread = 0.5 * (len(self.views) - 1) * SIDE_BY_SIDE_RADII * self._radius
        return spread, self._radius + spread, self._height

    def _build_gui(self) -> None:
        gui, replay = self.server.gui, self.replay
        gui.configure_theme(control_width="large")
        span = replay.end_s - replay.start_s
        step = 10.0 ** math.floor(math.log10(span / 1000.0)) if span > 0 else 1e-3
        recolours: dict[float, list[str]] = {}  # the recolour marks: time [s] -> the runs recoloured then
        for name, rec in zip(self.names, replay.recordings):
            if replay.start_s <= rec.recolour_s <= replay.end_s:
                recolours.setdefault(round(rec.recolour_s, 6), []).append(name)
        marks = [(t, "recolour" if len(names) == len(self.names) else f"{' and '.join(names)} recolour")
                 for t, names in sorted(recolours.items())]
        with gui.add_folder("Replay"):
            self.play_btn = gui.add_button("Play")
            self.pause_btn = gui.add_button("Pause")
            lo, hi = SPEED_RANGE
            self.speed_slider = gui.add_slider("Speed (x real time)", min=lo, max=hi, step=0.1,
                                               initial_value=replay.speed, marks=((lo, f"{lo:g}"), 1.0, (hi, f"{hi:g}")))
            self.time_slider = gui.add_slider("Time (s)", min=replay.start_s, max=max(replay.end_s, replay.start_s + step),
                                              step=step, initial_value=replay.start_s, marks=tuple(marks) or None)
            self.colouring_dd = gui.add_dropdown("Colouring", COLOURINGS, initial_value=replay.colouring)
        self._view_buttons()
        series = [viser.uplot.Series(label="revolutions")]
        for k, (name, (q, a)) in enumerate(zip(self.names, SERIES_COLOURS)):
            prefix = f"{name} " if len(self.names) > 1 else ""
            dash = {"dash": (8.0, 4.0)} if k else {}  # the second run's curves dashed
            series += [viser.uplot.Series(label=f"{prefix}quadrants %", stroke=q, width=2, **dash),
                       viser.uplot.Series(label=f"{prefix}annuli %", stroke=a, width=2, **dash)]
        empty = MixingCurve(np.zeros(0), np.zeros(0), np.zeros(0))
        self.plot = gui.add_uplot(
            data=chart_data(*(empty for _ in self.views)), series=tuple(series),
            scales={"x": viser.uplot.Scale(time=False, auto=True), "y": viser.uplot.Scale(auto=False, range=(0.0, 110.0))},
            title="% mixed vs revolutions since recolour", aspect=1.6)
        self._classroom_note()
        self.status_md = gui.add_markdown("starting…")

        self._wire(self.play_btn, "Play", None, lambda _: replay.play())
        self._wire(self.pause_btn, "Pause", None, lambda _: replay.pause())
        self._wire(self.speed_slider, "speed", check_speed, replay.set_speed)
        self._wire(self.time_slider, "time", lambda v: check_seek(v, replay.start_s, replay.end_s), replay.seek)
        self._wire(self.colouring_dd, "colouring", controls.check_colouring, replay.set_colouring)

    # ----- drawing (the replay's subscriber thread) -----------------------------------------
    def _draw(self, view: ReplayView) -> None:
        start = time.perf_counter()
        st = view.status
        with self._lock, self.server.atomic():
            for scene_view, snap in zip(self.views, view.scenes):
                scene_view.draw(snap, st["colouring"])
            self.time_slider.value = min(max(st["t"], self.time_slider.min), self.time_slider.max)
            lens = tuple(len(snap.curve.revolutions) for snap in view.scenes)
            if lens != self._curve_lens:
                self.plot.data = chart_data(*(snap.curve for snap in view.scenes))
                self._curve_lens = lens
            self.status_md.content = replay_markdown(view, self.names)
            self.last_drawn = view
        self.drawn += 1
        self.draw_times.append(time.perf_counter() - start)
        del self.draw_times[:-100]

    def close(self) -> None:
        """Stop drawing and stop the web server (the replay is the caller's to close)."""
        self._sub.close()
        super().close()
