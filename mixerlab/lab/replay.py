"""Replay: recorded run files played on one clock, published as Snapshots like the live lab's.

    replay = Replay(["runs/blade.h5", "runs/disc.h5"])   # one run, or two side by side
    sub = replay.subscribe(lambda view: draw(view.scenes))  # on its own thread, at most draw_hz a second
    replay.set_speed(2.0); replay.seek(1.5); replay.set_colouring("annuli"); replay.pause(); replay.play()
    replay.close()

One clock for all runs: simulated time t [s] advances at `speed` simulated seconds per wall second
while playing, within the span every run covers (the latest start to the earliest end), and each
run shows its last frame at or before t. A thread of its own publishes a ReplayView at most
`draw_hz` times a second, and only when something shown changed (a frame, the colouring, the
measured curve, the play state): while a frame stays on screen its Frame is the same object, so a
page sends its positions once. Requests are checked like the live lab's controls (one-line
ControlError) and apply at once; no Taichi is used.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from numbers import Real
from pathlib import Path

from mixerlab.lab.controls import ControlError, check_colouring
from mixerlab.lab.recording import Recording
from mixerlab.lab.snapshot import Snapshot, Subscription

log = logging.getLogger(__name__)

SPEED_RANGE = (0.1, 10.0)  # simulated seconds per wall second
DRAW_HZ = 15.0             # the most views published a second (130 000 spheres are 1.6 MB a frame)
MAX_RUNS = 2


def check_speed(value) -> float:
    """Playback speed [simulated s per wall s]: a finite number in SPEED_RANGE."""
    lo, hi = SPEED_RANGE
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(float(value)) \
            or not lo <= float(value) <= hi:
        raise ControlError(f"speed = {value!r}: must be a finite number in {lo:g}..{hi:g} (times real time)")
    return float(value)


def check_seek(value, start_s: float, end_s: float) -> float:
    """A time to seek to [s]: a finite number within the replayed span start_s..end_s."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(float(value)) \
            or not start_s <= float(value) <= end_s:
        raise ControlError(f"time = {value!r}: must be a finite number in {start_s:.4g}..{end_s:.4g} s "
                           f"(the span of the run)")
    return float(value)


@dataclass(frozen=True)
class ReplayView:
    """What a Replay publishes: the clock's status (t, start_s, end_s [s], speed, playing, phase,
    colouring, recolour_s: each run's recolour time [s]) and one Snapshot per run at that time (their
    status: the run's file, preset, impeller, frame and stage, % mixed at the frame)."""

    seq: int
    status: dict
    scenes: tuple[Snapshot, ...]


class Replay:
    """Plays one run file or two side by side (ValueError naming the file if one is not a run file
    with frames). colouring: the first shown (default the first run's protocol.colouring); play:
    start playing at once, from the start; draw_hz: the publish cap [1/s]; start: start the thread."""

    def __init__(self, paths: Sequence[str | Path], *, colouring: str | None = None, play: bool = True,
                 speed: float = 1.0, draw_hz: float = DRAW_HZ, start: bool = True):
        if not 1 <= len(paths) <= MAX_RUNS:
            raise ValueError(f"a replay plays 1 to {MAX_RUNS} run files, not {len(paths)}")
        self.recordings: list[Recording] = []
        try:
            for path in paths:
                self.recordings.append(Recording(path))
        except BaseException:
            for rec in self.recordings:
                rec.close()
            raise
        self.start_s = max(float(r.times[0]) for r in self.recordings)
        self.end_s = min(float(r.times[-1]) for r in self.recordings)
        if self.end_s < self.start_s:
            spans = ", ".join(f"{r.path.name} {r.times[0]:.4g}..{r.times[-1]:.4g} s" for r in self.recordings)
            for rec in self.recordings:
                rec.close()
            raise ValueError(f"the runs share no time to show on one clock: {spans}")
        self.colouring = check_colouring(colouring or self.recordings[0].config.protocol.colouring)
        self.speed = check_speed(speed)
        self.draw_hz = float(draw_hz)
        self.playing = bool(play)
        self._t = self.start_s
        self._wall = time.monotonic()
        self._lock = threading.Lock()      # the clock, the colouring and the subscribers
        self._wake = threading.Condition(self._lock)
        self._stop = False
        self._subscribers: list[Subscription] = []
        self._latest: ReplayView | None = None
        self._latest_cond = threading.Condition()
        self._seq = 0
        self.published = 0
        self._thread: threading.Thread | None = None
        if start:
            self.start()

    # ----- the clock and requests (any thread) ---------------------------------------------
    def _clock(self, wall: float) -> float:
        if not self.playing:
            return self._t
        return min(self.end_s, self._t + self.speed * (wall - self._wall))

    def time(self) -> float:
        """The clock's simulated time now [s]."""
        with self._lock:
            return self._clock(time.monotonic())

    def _set(self, **state) -> None:
        """Re-anchor the clock at now, then change state (under the lock) and wake the thread."""
        with self._lock:
            wall = time.monotonic()
            self._t, self._wall = self._clock(wall), wall
            for key, value in state.items():
                setattr(self, key, value)
            self._wake.notify()

    def play(self) -> None:
        """Play on from the clock's time (from the start once the end was reached)."""
        with self._lock:
            at_end = self._clock(time.monotonic()) >= self.end_s
        self._set(playing=True, **({"_t": self.start_s} if at_end else {}))

    def pause(self) -> None:
        self._set(playing=False)

    def seek(self, t: float) -> None:
        """Show time t [s] (check_seek: within start_s..end_s); playing goes on from there."""
        self._set(_t=check_seek(t, self.start_s, self.end_s))

    def set_speed(self, speed: float) -> None:
        """Simulated seconds per wall second (check_speed)."""
        self._set(speed=check_speed(speed))

    def set_colouring(self, colouring: str) -> None:
        """Colour by one of COLOURINGS (the labels of each are fixed at each run's recolour frame)."""
        self._set(colouring=check_colouring(colouring))

    # ----- subscribers (any thread), as Controller ------------------------------------------
    def subscribe(self, callback: Callable[[ReplayView], None]) -> Subscription:
        """Call `callback(view)` on a thread of its own for published views (latest wins)."""
        sub = Subscription(callback, self._unsubscribe)
        with self._lock:
            self._subscribers.append(sub)
        if self._latest is not None:
            sub.offer(self._latest)
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subscribers:
                self._subscribers.remove(sub)

    def latest(self) -> ReplayView | None:
        return self._latest

    def wait_for(self, predicate: Callable[[ReplayView], bool], timeout: float = 30.0) -> ReplayView:
        """Block until a published view satisfies predicate; TimeoutError if none does in time."""
        deadline = time.monotonic() + timeout
        with self._latest_cond:
            while True:
                view = self._latest
                if view is not None and predicate(view):
                    return view
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no matching replay view in {timeout} s; last status: "
                                       f"{None if view is None else view.status}")
                self._latest_cond.wait(left)

    # ----- the publishing thread -----------------------------------------------------------
    def start(self) -> None:
        if self._thread is None:
            for rec in self.recordings:
                rec.start_measuring()
            self._thread = threading.Thread(target=self._main, name="mixerlab-replay", daemon=True)
            self._thread.start()

    def _main(self) -> None:
        shown = None
        while True:
            with self._lock:
                if self._stop:
                    return
                wall = time.monotonic()
                t = self._clock(wall)
                if self.playing and t >= self.end_s:
                    self._t, self._wall, self.playing = self.end_s, wall, False
                state = (t, self.playing, self.speed, self.colouring)
            frames = tuple(rec.frame_at(t) for rec in self.recordings)
            key = (frames, state, tuple(rec.measured for rec in self.recordings))
            if key != shown:
                try:
                    self._publish(*state, frames)
                    shown = key
                except Exception:  # noqa: BLE001 - a file that cannot be read now: say so, try again
                    log.exception("replay: publishing failed")
            with self._lock:
                if not self._stop:
                    self._wake.wait(1.0 / self.draw_hz)

    def _publish(self, t: float, playing: bool, speed: float, colouring: str, frames: tuple[int, ...]) -> None:
        phase = "playing" if playing else ("ended" if t >= self.end_s else "paused")
        self._seq += 1
        scenes = []
        for k, (rec, i) in enumerate(zip(self.recordings, frames)):
            curve = rec.curve_until(i)
            status = {
                "phase": phase, "file": rec.path.name, "preset": rec.name, "n": rec.n,
                "impeller": rec.impeller_type, "rpm": float(rec.rpm[i]), "t": float(rec.times[i]),
                "frame": i, "frames": rec.n_frames, "stage": rec.stage_name(i), "recolour_s": rec.recolour_s,
                "revolutions_since_recolour": float(rec.revolutions[i - rec.recolour])
                if rec.recolour is not None and i >= rec.recolour else float("nan"),
                "percent_mixed_quadrants": float(curve.quadrants[-1]) if len(curve.quadrants) else float("nan"),
                "percent_mixed_annuli": float(curve.annuli[-1]) if len(curve.annuli) else float("nan"),
                "curve_measured": rec.measured / max(1, len(rec.revolutions)), "colouring": colouring,
            }
            scenes.append(Snapshot(seq=self._seq, frame=rec.frame(i, colouring), status=status,
                                   labels=rec.labels_at(i), curve=curve, shell=rec.shell, impeller=rec.impeller,
                                   geometry_id=k + 1))
        view = ReplayView(self._seq, {"phase": phase, "t": t, "start_s": self.start_s, "end_s": self.end_s,
                                      "speed": speed, "playing": playing, "colouring": colouring,
                                      "recolour_s": [rec.recolour_s for rec in self.recordings]}, tuple(scenes))
        with self._latest_cond:
            self._latest = view
            self._latest_cond.notify_all()
        self.published += 1
        with self._lock:
            subs = list(self._subscribers)
        for sub in subs:
            sub.offer(view)

    def close(self) -> None:
        """Stop the thread and the subscribers, close the files."""
        with self._lock:
            self._stop = True
            self._wake.notify()
            subs = list(self._subscribers)
        if self._thread is not None and threading.current_thread() is not self._thread:
            self._thread.join(timeout=10)
        for sub in subs:
            sub.close()
        for rec in self.recordings:
            rec.close()

    def __enter__(self) -> "Replay":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
