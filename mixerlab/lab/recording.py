"""A run file opened for replay: per-frame scalars in memory, positions read one frame at a time.

    rec = Recording("runs/paper-blade-quadrants.h5")
    i = rec.frame_at(0.5)                 # the frame shown at t = 0.5 s
    frame = rec.frame(i)                  # its positions only, read from the file now
    rec.labels["annuli"]                  # (N,) labels fixed at the recolour frame, from positions
    rec.curve_until(i)                    # % mixed from the recolour to frame i (measured in a thread)
    rec.close()

Built on io's public reader (read_run, open_run_h5, the layout's PARTICLES group).
The labels of every colouring are computed at the recolour frame from positions, as the live lab
does when it recolours (lab/loop.py), so any run is shown in any colouring; the recolour frame is
found as `mixerlab analyze` finds it (the first frame whose recorded stage is the recolour or later,
else the first frame whose recorded labels are all set). The % mixed curve, measured as the live
lab measures it, is computed once for the frames after the recolour by a background thread.
"""
from __future__ import annotations

import math
import threading
from pathlib import Path

import numpy as np

from mixerlab.analysis.bed import measure_bed
from mixerlab.analysis.labels import COLOUR_CLASSES, colour_labels
from mixerlab.analysis.mixing import mixing_state
from mixerlab.io.runfile import PARTICLES, open_run_h5, read_run
from mixerlab.lab.loop import MIX_CELL_DIAMETERS
from mixerlab.lab.snapshot import MixingCurve
from mixerlab.model.frame import Frame
from mixerlab.model.geometry import Shell, impeller_for
from mixerlab.protocol.schedule import RECOLOUR, STAGES
from mixerlab.settings.config import COLOURINGS, Config
from mixerlab.settings.errors import ConfigError

POSITIONS = f"{PARTICLES}/position/value"  # (F, N, 3) float32 [m], chunks of one frame (io/runfile.py)
_NOT_READ = np.zeros((0, 3), np.float32)     # a replayed Frame's v and omega: the page draws positions only


def recolour_frame(run) -> int | None:
    """Index of the run's recolour frame: the first whose stage observable is the recolour or later,
    else the first whose recorded labels are all set; None if the run has none."""
    stage = run.observables.get("stage")
    if stage is not None:
        hits = np.flatnonzero(np.asarray(stage) >= RECOLOUR)
        return int(hits[0]) if len(hits) else None
    for k in range(run.n_frames):
        if (run.labels_at(k) >= 0).all():
            return k
    return None


def percent_mixed(x: np.ndarray, labels: np.ndarray, radius: np.ndarray) -> float:
    """Mean % mixed of one colouring's labels at positions x (N, 3) [m], as the live lab measures it
    (cubic cells of MIX_CELL_DIAMETERS mean diameters, the random limit estimated); NaN when too few
    particles fill one cell."""
    cell = MIX_CELL_DIAMETERS * 2.0 * float(np.mean(radius))
    try:
        return mixing_state(x, labels, cell, n_classes=COLOUR_CLASSES, n_shuffles=0).percent_mixed_mean
    except (ValueError, IndexError):
        return float("nan")


class Recording:
    """One run file, read lazily (ValueError if it is not a MixerLab run file or has no frame).

    times [s], angle [rad], rpm [rev/min], stage (index into STAGES, -1 if not recorded): (F,);
    shell, impeller: the geometry from the run's parameters (impeller None when its mesh is gone);
    recolour: the recolour frame index or None; labels: colouring -> (N,) int32 fixed at it
    (-1 everywhere without one); revolutions: (K,) impeller revolutions since the recolour of
    frames recolour.. (K = 0 without one)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        run = read_run(self.path)
        if run.n_frames == 0:
            raise ValueError(f"{self.path} has no complete frame yet")
        self.config = Config.from_dict(run.parameters, source=str(self.path))
        self.name = self.config.name
        self.n = run.n_particles
        self.radius = run.radius
        self.times, self.angle, self.rpm = run.times, run.impeller_angle, run.rpm
        stage = run.observables.get("stage")
        self.stage = np.full(run.n_frames, -1) if stage is None else np.nan_to_num(stage, nan=-1).astype(int)
        shell = self.config.shell
        self.shell = Shell(shell.radius_m, shell.height_m, shell.lid)
        try:
            self.impeller = impeller_for(self.config)
        except ConfigError:  # a mesh impeller whose file is not on this machine: drawn without it
            self.impeller = None
        self.impeller_type = self.config.impeller.type
        self._file = open_run_h5(self.path)
        self._positions = self._file[POSITIONS]
        self._lock = threading.Lock()
        self._cached: tuple[int, np.ndarray] | None = None  # the frame index and positions read last
        self.recolour = recolour_frame(run)
        self.uncoloured = np.full(self.n, -1, np.int32)
        if self.recolour is None:
            self.labels = dict.fromkeys(COLOURINGS, self.uncoloured)
            self.revolutions = np.zeros(0)
        else:
            x = self.positions(self.recolour)
            R = shell.radius_m
            depth = measure_bed(x, self.radius, R).depth_m
            self.labels = {c: colour_labels(c, x, R, depth, float(self.angle[self.recolour])) for c in COLOURINGS}
            self.revolutions = np.abs(self.angle[self.recolour:] - self.angle[self.recolour]) / (2.0 * math.pi)
        self._quadrants = np.full(len(self.revolutions), np.nan)
        self._annuli = np.full(len(self.revolutions), np.nan)
        self.measured = 0  # curve points done (frames recolour .. recolour + measured - 1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._measure, name="mixerlab-replay-curve", daemon=True)

    @property
    def n_frames(self) -> int:
        return len(self.times)

    @property
    def recolour_s(self) -> float:
        """Time of the recolour frame [s], NaN without one."""
        return float(self.times[self.recolour]) if self.recolour is not None else float("nan")

    def frame_at(self, t: float) -> int:
        """The frame shown at time t [s]: the last one at or before t (the first before the run starts)."""
        return int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, self.n_frames - 1))

    def stage_name(self, i: int) -> str:
        return STAGES[self.stage[i]] if 0 <= self.stage[i] < len(STAGES) else "?"

    def positions(self, i: int) -> np.ndarray:
        """(N, 3) float32 positions [m] of frame i, one frame read from the file (h5py slicing)."""
        with self._lock:
            return self._positions[i]

    def frame(self, i: int, colouring: str) -> Frame:
        """Frame i with the labels of colouring (grey, -1, before the recolour); its positions are the
        same array while i stays, so a page sends them once."""
        if self._cached is None or self._cached[0] != i:
            self._cached = (i, self.positions(i))
        return Frame(t=float(self.times[i]), step=0, x=self._cached[1], v=_NOT_READ, omega=_NOT_READ,
                     radius=self.radius, labels=self.labels_at(i)[colouring], impeller_angle=float(self.angle[i]),
                     rpm=float(self.rpm[i]))

    def labels_at(self, i: int) -> dict[str, np.ndarray]:
        """The labels shown at frame i: those fixed at the recolour from it on, grey before it."""
        if self.recolour is not None and i >= self.recolour:
            return self.labels
        return dict.fromkeys(COLOURINGS, self.uncoloured)

    def curve_until(self, i: int) -> MixingCurve:
        """The % mixed curve from the recolour to frame i, as far as it is measured yet."""
        m = 0 if self.recolour is None or i < self.recolour else min(self.measured, i - self.recolour + 1)
        return MixingCurve(self.revolutions[:m].copy(), self._quadrants[:m].copy(), self._annuli[:m].copy())

    @property
    def curve_done(self) -> bool:
        return self.measured == len(self.revolutions)

    def start_measuring(self) -> None:
        """Measure the % mixed curve in a background thread (once)."""
        if not self._thread.is_alive() and not self.curve_done:
            self._thread.start()

    def _measure(self) -> None:
        for k in range(len(self.revolutions)):
            if self._stop.is_set():
                return
            x = self.positions(self.recolour + k)
            self._quadrants[k] = percent_mixed(x, self.labels["quadrants"], self.radius)
            self._annuli[k] = percent_mixed(x, self.labels["annuli"], self.radius)
            self.measured = k + 1

    def close(self) -> None:
        """Stop measuring and close the file."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=30)
        with self._lock:
            self._file.close()
