"""What the lab's loop publishes (Snapshot, MixingCurve), how a subscriber receives it (Subscription:
its own thread and a one-slot mailbox, latest wins), and the loop's rate meter."""
from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mixerlab.model.frame import Frame
from mixerlab.model.geometry import Blade, Disc

log = logging.getLogger(__name__)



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
class Rate:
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
