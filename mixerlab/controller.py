"""Controller: the one thread that owns Taichi, and the request box every other thread talks to.

    ctrl = Controller(Config.from_toml("presets/classroom.toml"))   # starts the loop thread
    ctrl.set_rpm(200); ctrl.set_impeller("disc"); ctrl.recolour()     # any thread, returns at once
    sub = ctrl.subscribe(lambda snap: draw(snap.frame, snap.status))  # called on its own thread
    ctrl.close()

Requests (DESIGN.md section 5) are recorded under a lock, the latest per key wins (`step_once`
adds up its steps instead), and nothing reaches the Simulator until the loop thread takes them
between two chunks of steps. The loop:

    build the Simulator (one per impeller kind, kept, so switching back and forth never rebuilds)
    settle the bed with the impeller at rest for protocol.settle_s (or load it from the bed cache),
    keep that state for `reset`, recolour, and then forever:
        take the pending requests and apply them
        step one chunk (its length adapts to stay near `chunk_s` of wall time)
        every `mix_sim_s` of simulated time or `mix_wall_s` of wall time: % mixed of the
            quadrant and the annulus colourings, both fixed at the last recolour
        at most `publish_hz` times a second: publish a Snapshot (Frame + status) to subscribers

Each subscriber has its own thread and a one-slot mailbox: a slow subscriber sees fewer
snapshots and never slows the loop. A SimulationError pauses the run and its message is published
as the status warning (reset brings the settled bed back).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import runtime
from .analysis.labels import annulus_labels, quadrant_labels
from .analysis.mixing import mixing_state
from .config import MAX_DT_FRACTION, Config, ConfigError, dt_fraction_of
from .frame import Frame
from .scene import Blade, Disc, Scene
from .simulator import SimulationError, Simulator

log = logging.getLogger(__name__)

IMPELLERS = ("blade", "disc")
COLOURINGS = ("quadrants", "annuli", "height")
PHASES = ("building", "settling", "running", "paused", "error", "stopped")
MIX_CELL_DIAMETERS = 3.5  # grid cell of the % mixed measure, in mean particle diameters
OVERLAP_WARNING = 0.05    # max overlap / d above which the status warns
DEFAULT_BED_CACHE = Path(".cache/beds")


_ACTIVE: list = []               # the Controller whose thread drives Taichi now (at most one)
_ACTIVE_LOCK = threading.Lock()


@dataclass(frozen=True)
class MixingCurve:
    """% mixed since the last recolour: revolutions (K,) of the impeller since then, and the
    mean % mixed of the quadrant (K,) and annulus (K,) colourings at those instants."""

    revolutions: np.ndarray
    quadrants: np.ndarray
    annuli: np.ndarray


@dataclass(frozen=True)
class Snapshot:
    """What the loop publishes: a Frame (t is the controller's simulated time [s]), the status
    dict (see Controller.status keys in `_status`), the colour labels fixed at the last recolour
    (`quadrants`, `annuli`: (N,) int32, -1 before the first recolour), the mixing curve, the
    shell and impeller geometry the physics uses, and a sequence number (increasing)."""

    seq: int
    frame: Frame
    status: dict
    labels: dict
    curve: MixingCurve
    shell: object
    impeller: Blade | Disc | None
    geometry_id: int


class Subscription:
    """A subscriber's mailbox and thread: `callback(snapshot)` runs on that thread with the latest
    snapshot; snapshots published while it is busy replace each other (latest wins)."""

    def __init__(self, callback: Callable[[Snapshot], None], on_close: Callable[["Subscription"], None]):
        self._callback = callback
        self._on_close = on_close
        self._cond = threading.Condition()
        self._pending: Snapshot | None = None
        self._closed = False
        self.delivered = 0
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="mixerlab-subscriber", daemon=True)
        self._thread.start()

    def offer(self, snapshot: Snapshot) -> None:
        with self._cond:
            if self._pending is not None:
                self.dropped += 1
            self._pending = snapshot
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                snap, self._pending = self._pending, None
            try:
                self._callback(snap)
                self.delivered += 1
            except Exception:  # a broken subscriber must not take the loop down
                log.exception("subscriber callback failed")

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._on_close(self)
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=5)


@dataclass
class _Rate:
    """Rates over a sliding window of about `window` seconds of wall time."""

    window: float = 1.0
    samples: list = field(default_factory=list)  # (wall, steps, sim_t)

    def add(self, wall: float, steps: int, sim_t: float) -> None:
        self.samples.append((wall, steps, sim_t))
        while len(self.samples) > 2 and wall - self.samples[1][0] > self.window:
            self.samples.pop(0)

    def rates(self) -> tuple[float, float]:
        """(steps per second, simulated seconds per wall second)."""
        if len(self.samples) < 2:
            return 0.0, 0.0
        (w0, s0, t0), (w1, s1, t1) = self.samples[0], self.samples[-1]
        dw = w1 - w0
        return ((s1 - s0) / dw, (t1 - t0) / dw) if dw > 0 else (0.0, 0.0)

    def reset(self) -> None:
        self.samples.clear()


class Controller:
    """Runs a Config in a thread that owns Taichi; other threads send requests. See the module doc.

    config: a Config or a preset path; overrides: dotted `key=value` applied to every preset read
    here (also on rebuild); presets: name -> preset path offered to `rebuild(preset=name)`;
    bed_cache: settled-bed cache directory (None: always settle); publish_hz: snapshot cap;
    chunk_s: target wall time of one chunk of steps [s]; mix_sim_s / mix_wall_s: how often % mixed
    is measured [s of simulated / wall time, whichever comes first]; ramp_rpm_per_s: the impeller
    speed follows the requested rpm at most this fast [rpm per simulated s] (a motor's spin-up: a
    blade jumping from rest to full speed overlaps the bed's contacts far more; 0 = at once);
    start: start the loop now.
    """

    def __init__(self, config: Config | str | Path, *, overrides: Sequence[str] = (),
                 presets: dict[str, str | Path] | None = None, bed_cache: str | Path | None = DEFAULT_BED_CACHE,
                 publish_hz: float = 15.0, chunk_s: float = 0.012, mix_sim_s: float = 0.1,
                 mix_wall_s: float = 0.5, ramp_rpm_per_s: float = 800.0, start: bool = True):
        self._overrides = tuple(overrides)
        self.presets = {k: Path(v) for k, v in (presets or {}).items()}
        if isinstance(config, (str, Path)):
            self._preset_path: Path | None = Path(config)
            config = Config.from_toml(config, self._overrides)
        else:
            self._preset_path = None
        self.config: Config = config
        self.bed_cache = Path(bed_cache) if bed_cache is not None else None
        self.publish_hz = float(publish_hz)
        self.chunk_s = float(chunk_s)
        self.mix_sim_s = float(mix_sim_s)
        self.mix_wall_s = float(mix_wall_s)
        self.ramp_rpm_per_s = float(ramp_rpm_per_s)

        self._lock = threading.Lock()           # guards _pending and _subscribers
        self._pending: dict[str, object] = {}
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._subscribers: list[Subscription] = []
        self._latest: Snapshot | None = None
        self._latest_cond = threading.Condition()
        self._seq = 0

        # targets: what the user asked for (applied by the loop thread only)
        imp = config.impeller
        self.rpm = float(imp.rpm)
        self.direction = int(imp.direction)
        self.impeller = imp.type if imp.type in IMPELLERS else "blade"
        self.colouring = {"quadrants": "quadrants", "annuli": "annuli"}.get(config.protocol.colouring, "height")
        self.paused = False
        self.dt_fraction = dt_fraction_of(config)

        # loop-thread state
        self.phase = "building"
        self.warning = ""
        self.sim: Simulator | None = None
        self._sims: dict[str, Simulator] = {}
        self._bed: tuple[dict, dict] | None = None
        self._t = 0.0
        self._revs = 0.0
        self._revs_at_recolour = 0.0
        self._labels = {"quadrants": None, "annuli": None}
        self._curve = ([], [], [])
        self._geometry_id = 0
        self._frame_cache = None
        self._chunk_steps = 10
        self._load = (0.0, 0.0)      # impeller torque [N m] and power [W], means over the last chunk
        self._step_wall = None       # EMA of wall seconds per step
        self._rate = _Rate()
        self._last_publish = 0.0
        self._publishes: list[float] = []
        self._last_mix_wall = 0.0
        self._last_mix_t = 0.0
        self.chunks = 0              # chunks stepped so far (tests watch it)
        self.timings: dict[str, float] = {}
        self.applied: list[tuple[int, str]] = []  # (chunk index, request key), last 200
        self._thread: threading.Thread | None = None
        self.loop_error: str | None = None
        if start:
            self.start()

    # ----- requests (any thread) -----------------------------------------------------------
    def _request(self, key: str, value: object = True) -> None:
        with self._lock:
            self._pending[key] = value
        self._wake.set()

    def set_rpm(self, rpm: float) -> None:
        """Impeller speed [rev/min], >= 0 (direction stays the preset's)."""
        rpm = float(rpm)
        if not math.isfinite(rpm) or rpm < 0:
            raise ValueError(f"rpm = {rpm!r}: must be a finite number >= 0")
        self._request("rpm", rpm)

    def set_impeller(self, kind: str) -> None:
        """Switch the impeller: 'blade' or 'disc' (state carried over, no recompile after the first)."""
        if kind not in IMPELLERS:
            raise ValueError(f"impeller '{kind}': allowed {', '.join(IMPELLERS)}")
        self._request("impeller", kind)

    def set_colouring(self, colouring: str) -> None:
        """What the particles are coloured by: 'quadrants', 'annuli' or 'height'."""
        if colouring not in COLOURINGS:
            raise ValueError(f"colouring '{colouring}': allowed {', '.join(COLOURINGS)}")
        self._request("colouring", colouring)

    def recolour(self) -> None:
        """Fix the quadrant and annulus labels by position now and restart the mixing curve."""
        self._request("recolour")

    def pause(self) -> None:
        self._request("paused", True)

    def resume(self) -> None:
        self._request("paused", False)

    def step_once(self, steps: int | None = None) -> None:
        """While paused, advance `steps` time steps (default: 10 ms of simulated time). Adds up."""
        with self._lock:
            self._pending["step"] = int(self._pending.get("step", 0)) + (0 if steps is None else max(1, int(steps)))
            if steps is None:
                self._pending["step_default"] = int(self._pending.get("step_default", 0)) + 1
        self._wake.set()

    def reset(self) -> None:
        """Back to the settled bed (instantly, from the state kept after settling), then recolour."""
        self._request("reset")

    def rebuild(self, preset: str | Path | None = None, count: int | None = None) -> None:
        """A new scene: another preset (a name from `presets` or a path) and/or particle count
        (particles.count; 0 = from the preset's bed depth). Settles again (or uses the cache)."""
        if count is not None and int(count) < 0:
            raise ValueError(f"count = {count!r}: must be >= 0")
        self._request("rebuild", (preset, None if count is None else int(count)))

    def set_quality(self, dt_fraction: float) -> None:
        """Time step as a fraction of the collision time t_c, in (0, 1/8]."""
        f = float(dt_fraction)
        if not (0 < f <= MAX_DT_FRACTION):
            raise ValueError(f"dt_fraction = {f!r}: must be in (0, {MAX_DT_FRACTION}]")
        self._request("quality", f)

    def pending(self) -> dict:
        """A copy of the requests not yet taken by the loop."""
        with self._lock:
            return dict(self._pending)

    # ----- subscribers (any thread) --------------------------------------------------------
    def subscribe(self, callback: Callable[[Snapshot], None]) -> Subscription:
        """Call `callback(snapshot)` on a thread of its own for published snapshots (latest wins)."""
        sub = Subscription(callback, self._unsubscribe)
        with self._lock:
            self._subscribers.append(sub)
        latest = self._latest
        if latest is not None:
            sub.offer(latest)
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subscribers:
                self._subscribers.remove(sub)

    def latest(self) -> Snapshot | None:
        """The last published snapshot (None before the first)."""
        return self._latest

    def wait_for(self, predicate: Callable[[Snapshot], bool], timeout: float = 30.0) -> Snapshot:
        """Block until a published snapshot satisfies predicate; TimeoutError (with the status) if not."""
        deadline = time.monotonic() + timeout
        with self._latest_cond:
            while True:
                snap = self._latest
                if snap is not None and predicate(snap):
                    return snap
                if self.loop_error:
                    raise RuntimeError(f"controller loop failed: {self.loop_error}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no matching snapshot in {timeout} s; last status: "
                                       f"{None if snap is None else snap.status}")
                self._latest_cond.wait(left)

    # ----- lifecycle -----------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._main, name="mixerlab-sim", daemon=True)
        self._thread.start()

    def close(self, timeout: float = 30.0) -> None:
        """Stop the loop (after its current chunk), free the fields and stop the subscribers."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None and threading.current_thread() is not self._thread:
            self._thread.join(timeout)
        with self._lock:
            subs = list(self._subscribers)
        for sub in subs:
            sub.close()

    def __enter__(self) -> "Controller":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ----- the loop (simulation thread only) -----------------------------------------------
    def _main(self) -> None:
        try:
            with _ACTIVE_LOCK:
                if _ACTIVE and _ACTIVE[0] is not self:
                    raise RuntimeError("another Controller is running in this process: close it first "
                                       "(Taichi can only be driven from one thread)")
                _ACTIVE[:] = [self]
            self._build(self.config)  # runtime.init re-initialises Taichi on this thread
            while not self._stop.is_set():
                self._iterate()
        except Exception as exc:  # noqa: BLE001 - reported through the status
            self.loop_error = f"{type(exc).__name__}: {exc}"
            log.error("controller loop failed:\n%s", traceback.format_exc())
            self.phase, self.warning = "error", self.loop_error
            try:
                self._publish(force=True)
            except Exception:  # noqa: BLE001
                pass
        finally:
            self._free()
            with _ACTIVE_LOCK:
                if _ACTIVE and _ACTIVE[0] is self:
                    _ACTIVE.clear()
            self.phase = "stopped"
            with self._latest_cond:
                self._latest_cond.notify_all()

    def _free(self) -> None:
        for sim in self._sims.values():
            if sim._generation == runtime.generation():
                sim.close()
        self._sims.clear()
        self.sim = None

    def _take(self) -> dict:
        with self._lock:
            pending, self._pending = self._pending, {}
            self._wake.clear()
        return pending

    def _requeue(self, req: dict) -> None:
        """Put taken requests back under any made since (those win; step counts add up)."""
        with self._lock:
            merged = {**req, **self._pending}
            for key in ("step", "step_default"):
                if key in req and key in self._pending:
                    merged[key] = req[key] + self._pending[key]
            self._pending = merged

    def _iterate(self) -> None:
        requests = self._take()
        if requests:
            self._apply(requests)
        if self._stop.is_set():
            return
        steps = int(requests.get("step", 0))
        if requests.get("step_default"):
            steps += requests["step_default"] * max(1, round(0.01 / self.sim.dt))
        if self.phase == "running" and not self.paused:
            self._chunk(self._chunk_steps)
            self._after_chunk()
        elif self.phase in ("running", "paused") and steps > 0:
            done = 0
            while done < steps and not self._stop.is_set():
                n = min(self._chunk_steps, steps - done)
                self._chunk(n)
                done += n
                if self.phase == "error":
                    break
            self._after_chunk(force=True)
        else:
            if requests:
                self._publish(force=True)
            elif time.perf_counter() - self._last_publish > 0.5:
                self._publish(force=True)  # keep the status fresh while idle
            self._wake.wait(0.1)

    def _apply(self, req: dict) -> None:
        """Apply requests in a fixed order: rebuild, reset, impeller, quality, rpm, colouring,
        recolour, pause."""
        chunk = self.chunks

        def note(key):
            self.applied.append((chunk, key))
            del self.applied[:-200]

        if "rebuild" in req:
            note("rebuild")
            preset, count = req["rebuild"]
            try:
                config, path = self._config_for(preset, count)
                self._build(config)
            except (ConfigError, ValueError, OSError) as exc:
                self.warning = f"rebuild refused: {exc}"
                if self.phase == "settling":
                    self._settle()  # finish the bed that the refused rebuild interrupted
            else:
                self._preset_path = path
                # what was asked before the rebuild is about the old scene, except these
                req = {k: v for k, v in req.items() if k in ("paused", "colouring", "impeller", "rpm", "quality")}
        if "reset" in req:
            note("reset")
            self._reset()
        if "impeller" in req:
            note("impeller")
            self._switch(str(req["impeller"]))
        if "quality" in req:
            note("quality")
            self.dt_fraction = float(req["quality"])
            for sim in self._sims.values():
                sim.dt = self.dt_fraction * sim.t_c
            self._step_wall = None
        if "rpm" in req:
            note("rpm")
            self.rpm = float(req["rpm"])
            if self.ramp_rpm_per_s <= 0 and self.phase in ("running", "paused", "error"):
                self.sim.set_rpm(self.rpm)
        if "colouring" in req:
            note("colouring")
            self.colouring = str(req["colouring"])
            self._label_sim()
        if "recolour" in req:
            note("recolour")
            if self.phase in ("running", "paused"):
                self._recolour()
        if "paused" in req:
            note("paused")
            self.paused = bool(req["paused"])
            if self.phase in ("running", "paused"):
                self.phase = "paused" if self.paused else "running"
            elif self.phase == "error" and not self.paused:
                self.paused = True  # a tripped guard needs a reset first

    def _config_for(self, preset, count) -> tuple[Config, Path | None]:
        """The Config of a rebuild request and the preset path it was read from."""
        path = self._preset_path
        if preset is not None:
            path = self.presets.get(str(preset), Path(preset))
        overrides = list(self._overrides)
        if count is not None:
            overrides.append(f"particles.count={count}")
        if path is None:
            if count is None:
                return self.config, None
            return self.config.replace(particles=dataclasses.replace(self.config.particles, count=count)), None
        return Config.from_toml(path, overrides), Path(path)

    # ----- build, settle, reset, switch ----------------------------------------------------
    def _impeller_for(self, kind: str, config: Config) -> Blade | Disc:
        imp, R = config.impeller, config.shell.radius_m
        if kind == "disc":
            return Disc(imp.disc_radius(R))
        return Blade(imp.blade_arms, imp.blade_tip_radius(R), imp.blade_height_m, imp.blade_thickness_m,
                     imp.blade_floor_clearance_m)

    def _new_sim(self, scene: Scene, config: Config) -> Simulator:
        num = config.numerics
        sim = Simulator(scene, arch=num.arch, precision=num.precision, threads=num.threads)
        sim.dt = self.dt_fraction * sim.t_c
        return sim

    def _build(self, config: Config) -> None:
        """Build the scene of config, settle it (or load the cached bed) and start running.

        The first build takes rpm, impeller and time step from config; a rebuild keeps the ones
        chosen since (the bed settles with the preset's impeller, then switches). The new scene
        and its Simulator are made before the old ones are freed: when that raises (ConfigError:
        the scene cannot be filled, or the Simulator refuses it) the old scene is kept, in the
        phase it was in (unless other numerics settings re-initialised Taichi, freeing its fields)."""
        first = self.sim is None
        phase = self.phase
        self.phase = "building"
        self.warning = ""
        self._publish(force=True)
        start = time.perf_counter()
        preset_kind = config.impeller.type if config.impeller.type in IMPELLERS else "blade"
        wanted = preset_kind if first else self.impeller
        if first:
            self.dt_fraction = dt_fraction_of(config)
        try:
            scene = Scene.from_config(config).replace(impeller=self._impeller_for(preset_kind, config))
            sim = self._new_sim(scene, config)
        except Exception:
            self.phase = phase
            raise
        if phase == "error":
            self.paused = False  # a fresh scene starts running
        self._free()
        self.config = config
        self.impeller = preset_kind
        self._sims = {preset_kind: sim}
        self.sim = sim
        self._bed = None
        self._geometry_id += 1
        self._t = 0.0
        self._revs = 0.0
        self._labels = {"quadrants": None, "annuli": None}
        self._curve = ([], [], [])
        self._frame_cache = None
        self._step_wall = None
        self._rate.reset()
        self.timings["build_s"] = time.perf_counter() - start
        self._settle()
        if wanted != self.impeller and self.phase in ("running", "paused"):
            self._switch(wanted)

    def _settle(self) -> None:
        sim, config = self.sim, self.config
        start = time.perf_counter()
        bed = None
        if self.bed_cache is not None and self.impeller == config.impeller.type:
            from . import bedcache
            bed = bedcache.load_bed(self.bed_cache, config)
        if bed is not None:
            bed.restore(sim)
            self._t = sim.t
            self.timings["settle_source"] = "cache"
        else:
            self.phase = "settling"
            sim.set_rpm(0.0)
            end = round(config.protocol.settle_s / sim.dt)
            while sim.steps < end and not self._stop.is_set():
                req = self._take()
                self._requeue(req)  # everything waits for the bed
                if "rebuild" in req:  # abandon this bed for the new scene
                    return
                self._chunk(min(self._chunk_steps, end - sim.steps), ramp=False)
                if self.phase == "error":
                    return
                self._publish()
            if self._stop.is_set():
                return
            self.timings["settle_source"] = "settled"
            if self.bed_cache is not None and self.impeller == config.impeller.type:
                from . import bedcache
                from .protocol import Protocol
                frame = sim.frame()
                try:
                    bedcache.save_bed(self.bed_cache, config, sim, Protocol(config, sim).observables(frame))
                except Exception as exc:  # noqa: BLE001 - a cache that cannot be written is no reason to stop
                    log.warning("could not write the bed cache: %s", exc)
        self.timings["settle_s"] = time.perf_counter() - start
        self._bed = sim.save_state()
        self._bed_t = self._t
        self._start_running()

    def _start_running(self) -> None:
        self.sim.control.direction = self.direction
        if self.ramp_rpm_per_s <= 0:
            self.sim.set_rpm(self.rpm)  # else the rpm ramps up from the bed's rest in _chunk
        self.phase = "paused" if self.paused else "running"
        self._recolour()
        self._rate.reset()
        self._publish(force=True)

    def _reset(self) -> None:
        if self._bed is None:
            return
        start = time.perf_counter()
        arrays, meta = self._bed
        self._load_into(self.sim, arrays, meta)
        if self.phase == "error":
            self.paused = False  # the user reset a tripped run: go on from the bed
        self._t = self._bed_t
        self._revs = 0.0
        self.warning = ""
        self._step_wall = None
        self._start_running()
        self.timings["reset_s"] = time.perf_counter() - start

    def _load_into(self, sim: Simulator, arrays: dict, meta: dict) -> None:
        """load_state, with the wall-history slots fitted to this simulator's walls (a blade has
        3 + plates, a disc 3: plate slots are dropped or start empty)."""
        arrays = dict(arrays)
        have = arrays["xi_wall"]
        shape = sim.state.xi_wall.shape + (3,)
        if have.shape != shape:
            fitted = np.zeros(shape, have.dtype)
            if have.shape[0] == shape[0]:
                w = min(have.shape[1], shape[1])
                fitted[:, :w] = have[:, :w]
            arrays["xi_wall"] = fitted
        if isinstance(sim.scene.impeller, Blade):
            self.timings["blade_moved"] = _make_room_for_blade(arrays, meta, sim.scene)
        sim.load_state(arrays, meta)

    def _switch(self, kind: str) -> None:
        if kind == self.impeller or self.sim is None:
            return
        start = time.perf_counter()
        arrays, meta = self.sim.save_state()
        target = self._sims.get(kind)
        built = target is None
        if built:
            scene = self.sim.scene.replace(impeller=self._impeller_for(kind, self.config))
            target = self._new_sim(scene, self.config)
            self._sims[kind] = target
        self._load_into(target, arrays, meta)
        target.dt = self.dt_fraction * target.t_c
        target.control.direction = self.direction
        target.set_rpm(self.rpm if self.phase != "settling" else 0.0)
        self.sim = target
        self.impeller = kind
        self._geometry_id += 1
        self._step_wall = None
        self.timings["switch_s"] = time.perf_counter() - start
        self.timings["switch_built"] = built
        self._publish(force=True)  # the first snapshot of the new impeller is the state at the switch

    # ----- stepping and measuring ----------------------------------------------------------
    def _chunk(self, n: int, ramp: bool = True) -> None:
        """Step n steps (the only place the loop advances the Simulator); with `ramp`, first move
        the impeller speed toward the requested rpm by at most ramp_rpm_per_s * n * dt."""
        sim = self.sim
        n = max(1, int(n))
        if ramp and sim.control.rpm != self.rpm:
            cur, most = sim.control.rpm, self.ramp_rpm_per_s * n * sim.dt
            new = self.rpm if most <= 0 or abs(self.rpm - cur) <= most else cur + math.copysign(most, self.rpm - cur)
            sim.set_rpm(new)
        spin = abs(sim.control.spin)
        start = time.perf_counter()
        try:
            sim.step(n)
        except SimulationError as exc:
            self.phase, self.paused = "error", True
            self.warning = f"stability guard tripped, run paused (reset to go on): {exc}"
            self._publish(force=True)
            return
        wall = time.perf_counter() - start
        self._load = sim.take_impeller_means()
        self.chunks += 1
        self._t += n * sim.dt
        self._revs += spin * n * sim.dt / (2 * math.pi)
        per_step = wall / n
        # adapt: the EMA ignores one slow chunk (a first-call compile) by clamping the change
        if self._step_wall is None:
            self._step_wall = per_step
        else:
            self._step_wall = min(max(0.7 * self._step_wall + 0.3 * per_step, 0.5 * self._step_wall),
                                  2.0 * self._step_wall)
        self._chunk_steps = int(min(5000, max(1, self.chunk_s / max(self._step_wall, 1e-7))))
        self._rate.add(time.perf_counter(), sim.steps, self._t)

    def _after_chunk(self, force: bool = False) -> None:
        now = time.perf_counter()
        if self.phase != "error" and self._labels["quadrants"] is not None and (
                force or now - self._last_mix_wall >= self.mix_wall_s or self._t - self._last_mix_t >= self.mix_sim_s):
            self._measure_mixing(self._frame())
        self._publish(force=force)
        time.sleep(0.0005)  # let the server's threads have the GIL for a moment

    def _frame(self) -> Frame:
        """sim.frame() with t the controller's time, read once per (simulator, step, labels)."""
        sim = self.sim
        key = (id(sim), sim.steps, id(sim.labels), sim.control.angle)
        if self._frame_cache is None or self._frame_cache[0] != key:
            self._frame_cache = (key, dataclasses.replace(sim.frame(), t=self._t))
        return self._frame_cache[1]

    def _label_sim(self) -> None:
        """The Frame's labels: those of the colouring shown (quadrants while colouring by height)."""
        key = "annuli" if self.colouring == "annuli" else "quadrants"
        if self.sim is not None and self._labels[key] is not None:
            self.sim.set_labels(self._labels[key])

    def _recolour(self) -> None:
        frame = self._frame()
        angle = math.fmod(frame.impeller_angle, 2 * math.pi)
        self._labels = {"quadrants": quadrant_labels(frame.x, angle),
                        "annuli": annulus_labels(frame.x, self.config.shell.radius_m, 4)}
        self._label_sim()
        self._revs_at_recolour = self._revs
        self._curve = ([], [], [])
        self._measure_mixing(frame)

    def _measure_mixing(self, frame: Frame) -> None:
        start = time.perf_counter()
        cell = MIX_CELL_DIAMETERS * 2.0 * float(np.mean(frame.radius))
        values = []
        for key in ("quadrants", "annuli"):
            try:
                values.append(mixing_state(frame.x, self._labels[key], cell, n_classes=4, n_shuffles=0).percent_mixed_mean)
            except (ValueError, IndexError):  # too few particles for one used cell
                values.append(float("nan"))
        revs, q, a = self._curve
        revs.append(self._revs - self._revs_at_recolour)
        q.append(values[0])
        a.append(values[1])
        self._last_mix_wall = time.perf_counter()
        self._last_mix_t = self._t
        self.timings["mixing_s"] = self._last_mix_wall - start

    # ----- publishing ----------------------------------------------------------------------
    def _status(self, diag: dict) -> dict:
        sim = self.sim
        steps_s, rtf = self._rate.rates()
        now = time.perf_counter()
        self._publishes = [p for p in self._publishes if now - p <= 2.0]
        fps = (len(self._publishes) - 1) / (self._publishes[-1] - self._publishes[0]) if len(self._publishes) > 2 else 0.0
        mean_d = 2.0 * float(np.mean(sim.scene.radius))
        warning = self.warning
        overlap = diag.get("max_overlap", 0.0)
        if not warning and overlap > OVERLAP_WARNING:
            warning = (f"large overlaps: {100 * overlap:.1f} % of d (over {100 * OVERLAP_WARNING:.0f} %): "
                       "lower the rpm or choose a finer time step")
        _, q, a = self._curve
        return {
            "phase": self.phase, "paused": self.paused, "preset": self.config.name,
            "t": self._t, "steps": sim.steps, "revolutions": self._revs,
            "revolutions_since_recolour": self._revs - self._revs_at_recolour,
            "steps_per_s": steps_s, "realtime_factor": rtf, "publish_fps": fps,
            "n": sim.scene.n, "mean_diameter_m": mean_d, "max_overlap": overlap,
            "kinetic_energy_J": diag.get("kinetic_energy", 0.0), "contacts": diag.get("contacts", 0),
            "rpm": sim.control.rpm, "target_rpm": self.rpm, "direction": self.direction,
            "impeller": self.impeller, "impeller_angle": sim.control.angle, "colouring": self.colouring,
            "dt": sim.dt, "dt_fraction": self.dt_fraction, "chunk_steps": self._chunk_steps,
            "percent_mixed_quadrants": q[-1] if q else float("nan"),
            "percent_mixed_annuli": a[-1] if a else float("nan"),
            "impeller_torque_Nm": self._load[0], "impeller_power_W": self._load[1],
            "warning": warning, "timings": dict(self.timings), "chunks": self.chunks,
        }

    def _publish(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last_publish < 1.0 / self.publish_hz:
            return
        sim = self.sim
        if sim is None:
            return
        self._last_publish = now
        self._publishes.append(now)
        frame = self._frame()
        diag = sim.diagnostics() if self.phase != "building" else {}
        revs, q, a = self._curve
        n = sim.scene.n
        labels = {k: (v if v is not None else np.full(n, -1, np.int32)) for k, v in self._labels.items()}
        self._seq += 1
        snap = Snapshot(seq=self._seq, frame=frame, status=self._status(diag), labels=labels,
                        curve=MixingCurve(np.array(revs), np.array(q), np.array(a)),
                        shell=sim.scene.shell, impeller=sim.scene.impeller, geometry_id=self._geometry_id)
        with self._latest_cond:
            self._latest = snap
            self._latest_cond.notify_all()
        with self._lock:
            subs = list(self._subscribers)
        for sub in subs:
            sub.offer(snap)


def blade_intrusions(x: np.ndarray, radius: np.ndarray, blade: Blade, angle: float, tolerance: float = 0.0) -> np.ndarray:
    """Mask (N,) of spheres (centres x (N, 3) [m], radii (N,) [m]) that a blade at `angle` [rad]
    would overlap by more than `tolerance` [m]: the same plate boxes as kernels/walls.py."""
    inside = np.zeros(len(x), bool)
    step = (1.0 if blade.full_plates else 2.0) * math.pi / blade.plates
    lo = np.array([-blade.tip_radius if blade.full_plates else 0.0, -0.5 * blade.thickness, blade.floor_clearance])
    hi = np.array([blade.tip_radius, 0.5 * blade.thickness, blade.floor_clearance + blade.height])
    for k in range(blade.plates):
        c, s = math.cos(angle + k * step), math.sin(angle + k * step)
        q = np.stack([x[:, 0] * c + x[:, 1] * s, -x[:, 0] * s + x[:, 1] * c, x[:, 2]], axis=1)
        d = np.linalg.norm(q - np.clip(q, lo, hi), axis=1)
        inside |= d < radius - tolerance
    return inside


def _make_room_for_blade(arrays: dict, meta: dict, scene: Scene) -> int:
    """Before a blade appears in a bed that grew into its place (after a disc, or a bed settled
    with a disc): turn it to the angle that cuts the fewest spheres, and lift those spheres onto a
    loose lattice above the bed, at rest, where they fall back in. Edits arrays/meta in place;
    returns how many spheres were moved."""
    blade = scene.impeller
    x = np.asarray(arrays["x"], float)
    r = scene.radius[np.asarray(arrays["ids"])]
    tol = 0.02 * 2.0 * float(r.mean())  # the contact law takes small overlaps in its stride
    angle = float(meta["angle"])
    hit = blade_intrusions(x, r, blade, angle, tol)
    if not hit.any():
        return 0
    trials = angle + np.linspace(0.0, 2.0 * math.pi, 181)[:-1]
    counts = [int(blade_intrusions(x, r, blade, a, tol).sum()) for a in trials]
    best = int(np.argmin(counts))
    angle = float(trials[best])
    hit = blade_intrusions(x, r, blade, angle, tol)
    meta["angle"] = angle
    if not hit.any():
        return 0
    # a square lattice of spacing 1.1 d_max inside the shell, layer on layer above everything
    d = 2.0 * float(r.max())
    spacing = 1.1 * d
    R = (scene.shell.radius if scene.shell is not None else float(np.abs(x[:, :2]).max())) - 0.6 * d
    g = np.arange(-R, R + 1e-12, spacing)
    gx, gy = np.meshgrid(g, g)
    keep = gx**2 + gy**2 <= R * R
    layer = np.stack([gx[keep], gy[keep]], axis=1)
    # lift clear of the blade's top too, so no lifted sphere lands inside it
    z = max(float((x[:, 2] + r).max()), blade.floor_clearance + blade.height) + 0.6 * d
    spots = []
    while len(spots) < hit.sum():
        spots.extend(np.column_stack([layer, np.full(len(layer), z)]))
        z += spacing
    idx = np.nonzero(hit)[0]
    spots = np.asarray(spots[:len(idx)], dtype=x.dtype)
    for name in ("x", "v", "omega"):
        arrays[name] = np.array(arrays[name], copy=True)
    arrays["x"][idx] = spots
    arrays["v"][idx] = 0.0
    arrays["omega"][idx] = 0.0
    return int(len(idx))

