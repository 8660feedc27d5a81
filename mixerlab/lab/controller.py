"""Controller: the one thread that owns Taichi, and the request box every other thread talks to.

    ctrl = Controller(Config.from_toml("presets/classroom.toml"))   # starts the loop thread
    ctrl.set_rpm(200); ctrl.set_impeller("disc"); ctrl.recolour()     # any thread, returns at once
    sub = ctrl.subscribe(lambda snap: draw(snap.frame, snap.status))  # called on its own thread
    ctrl.close()

Requests are recorded under a lock, the latest per key wins (`step_once`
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

import logging
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path


from mixerlab.engine.simulator import Simulator
from mixerlab.io.bedcache import DEFAULT_DIRECTORY as DEFAULT_BED_CACHE
from mixerlab.settings.config import COLOURINGS, Config, dt_fraction_of
from mixerlab.lab.controls import check_choice, check_colouring, check_count, check_quality, check_rpm
from mixerlab.lab.loop import SimulationLoop
from mixerlab.lab.scenes import LAB_IMPELLERS, lab_kind
from mixerlab.lab.snapshot import Rate, Snapshot, Subscription

log = logging.getLogger(__name__)


class Controller(SimulationLoop):
    """Runs a Config in a thread that owns Taichi; other threads send requests. See the module doc.

    config: a Config or a preset path; overrides: dotted `key=value` applied to every preset read
    here (also on rebuild); presets: name -> preset path, the allow-list of `rebuild(preset=name)`
    (no other name is looked up, and no path is ever taken from a request);
    bed_cache: settled-bed cache directory (None: always settle); publish_hz: snapshot cap;
    chunk_s: target wall time of one chunk of steps [s]; mix_sim_s / mix_wall_s: how often % mixed
    is measured [s of simulated / wall time, whichever comes first]; ramp_rpm_per_s: the impeller
    speed follows the requested rpm at most this fast [rpm per simulated s] (a motor's spin-up: a
    blade jumping from rest to full speed overlaps the bed's contacts far more; 0 = at once);
    memory_budget_mb: the simulators kept for switching back to an impeller may hold this much
    [MB] of fields together (the least recently used go first; the current one always stays);
    start: start the loop now.
    """

    def __init__(self, config: Config | str | Path, *, overrides: Sequence[str] = (),
                 presets: dict[str, str | Path] | None = None, bed_cache: str | Path | None = DEFAULT_BED_CACHE,
                 publish_hz: float = 15.0, chunk_s: float = 0.012, mix_sim_s: float = 0.1,
                 mix_wall_s: float = 0.5, ramp_rpm_per_s: float = 800.0, memory_budget_mb: float = 2048.0,
                 start: bool = True):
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
        self.memory_budget_bytes = 1e6 * float(memory_budget_mb)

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
        self.impeller = lab_kind(config)
        self.colouring = config.protocol.colouring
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
        self._labels = dict.fromkeys(COLOURINGS)
        self._curve = ([], [], [])
        self._geometry_id = 0
        self._frame_cache = None
        self._chunk_steps = 10
        self._load = (0.0, 0.0)      # impeller torque [N m] and power [W], means over the last chunk
        self._step_wall = None       # EMA of wall seconds per step
        self._rate = Rate()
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
        """Impeller speed [rev/min] (lab.controls.check_rpm: the slider's range and the tip-speed
        limit at the current time step; direction stays the preset's). ControlError if refused."""
        self._request("rpm", check_rpm(rpm, self.config, self.dt_fraction))

    @property
    def impellers(self) -> tuple[str, ...]:
        """The impellers the lab offers: LAB_IMPELLERS, and 'mesh' when the preset has its own mesh."""
        return LAB_IMPELLERS + (("mesh",) if lab_kind(self.config) == "mesh" else ())

    def set_impeller(self, kind: str) -> None:
        """Switch the impeller: one of `impellers` (state carried over, no recompile after the first)."""
        self._request("impeller", check_choice("impeller", kind, self.impellers))

    def set_colouring(self, colouring: str) -> None:
        """What the particles are coloured by: one of COLOURINGS (labels fixed at the last recolour)."""
        self._request("colouring", check_colouring(colouring))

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

    def rebuild(self, preset: str | None = None, count: int | None = None) -> None:
        """A new scene: another preset (a name in `presets`, the allow-list) and/or particle count
        (particles.count, 0..lab.controls.MAX_COUNT; 0 = from the preset's bed depth). Settles again
        (or uses the cache). ControlError if refused; nothing is read then."""
        if preset is not None:
            preset = check_choice("preset", preset, self.presets)
        self._request("rebuild", (preset, None if count is None else check_count(count)))

    def set_quality(self, dt_fraction: float) -> None:
        """Time step as a fraction of the collision time t_c (lab.controls.check_quality)."""
        self._request("quality", check_quality(dt_fraction, self.config, self.rpm))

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
