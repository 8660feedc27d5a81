"""Where a run file stands (no Taichi): finished, being written, stopped by a guard, or stopped and
resumable, with its progress, its stepping rate and, while unfinished, the time it still needs."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mixerlab.io import load_checkpoint, read_run
from mixerlab.io.lock import lock_owner
from mixerlab.protocol.schedule import STAGES, Schedule, reached_end
from mixerlab.settings.config import Config

RATE_FRAMES = 20  # the stepping rate is taken over the last this many frames
WALL = "wall_s"   # the runner's observable: wall-clock seconds that led to each frame, summed over resumes


def run_is_complete(path: Path) -> bool:
    """True when the run file at path exists and holds its protocol's last step."""
    if not path.exists():
        return False
    run = read_run(path)
    return run.n_frames > 0 and reached_end(Config.from_dict(run.parameters), int(run.steps[-1]), float(run.times[-1]))


@dataclass(frozen=True)
class RunStatus:
    """One run file's standing. state: "complete", "running", "guard stop", "stopped" (a checkpoint
    to --resume from) or "stopped, no checkpoint"; detail says more in words. t_s, end_s: last
    frame's and the protocol's end time [s]; steps, end_steps likewise in steps; stage: the last
    frame's stage; steps_per_s, particle_steps_per_s: the median rate of the last RATE_FRAMES frames
    of wall time (NaN when the file has no wall_s series, e.g. from a MixerLab before it); remaining_s: the wall
    time [s] the rest of the protocol takes at that rate (0 when complete, NaN when unknown)."""

    path: str
    name: str
    state: str
    detail: str
    t_s: float
    end_s: float
    steps: int
    end_steps: int
    stage: str
    frames: int
    particles: int
    steps_per_s: float
    particle_steps_per_s: float
    remaining_s: float

    @property
    def percent_done(self) -> float:
        return 100.0 * self.steps / self.end_steps if self.end_steps else math.nan

    def to_dict(self) -> dict:
        return asdict(self) | {"percent_done": self.percent_done}


def run_status(path: Path) -> RunStatus:
    """The standing of the run file at path (which must exist and be a MixerLab run file)."""
    run = read_run(path)
    config = Config.from_dict(run.parameters)
    steps = int(run.steps[-1]) if run.n_frames else 0
    t = float(run.times[-1]) if run.n_frames else 0.0
    schedule = Schedule.from_config(config, t / steps) if steps > 0 else None
    end_steps = schedule.run_end if schedule else 0
    rate = _steps_per_second(run)
    state, detail = _state(path, run, reached_end(config, steps, t))
    remaining = 0.0 if state == "complete" else (end_steps - steps) / rate if rate > 0 and end_steps else math.nan
    return RunStatus(path=str(path), name=config.name, state=state, detail=detail, t_s=t,
                     end_s=end_steps * schedule.dt if schedule else math.nan, steps=steps, end_steps=end_steps,
                     stage=STAGES[schedule.stage(steps)] if schedule else STAGES[0], frames=run.n_frames,
                     particles=run.n_particles, steps_per_s=rate, particle_steps_per_s=rate * run.n_particles,
                     remaining_s=remaining)


def _steps_per_second(run) -> float:
    """Steps per wall-clock second: the median of the rates of the last RATE_FRAMES frame intervals
    that have wall times, so that a pause within a few of them (a SIGSTOP, a machine asleep: the
    wall clock runs on) leaves it alone; NaN if none."""
    wall = run.observables.get(WALL)
    if wall is None:
        return math.nan
    known = np.flatnonzero(np.isfinite(wall))[-RATE_FRAMES:]
    dt, dn = np.diff(wall[known]), np.diff(run.steps[known])
    rates = dn[dt > 0] / dt[dt > 0]
    return float(np.median(rates)) if rates.size else math.nan


def _state(path: Path, run, finished: bool) -> tuple[str, str]:
    if finished:
        return "complete", "the whole protocol"
    owner = lock_owner(path)
    if owner is not None:
        return "running", f"written by {owner}"
    if run.stop is not None:
        return "guard stop", f"at t = {run.stop['t']:.4f} s: {run.stop['diagnosis']}"
    checkpoint = path.with_suffix(".ckpt.h5")
    try:
        meta = load_checkpoint(checkpoint, arrays=False)[1]
    except (OSError, ValueError, KeyError):
        return "stopped, no checkpoint", "start it again with --overwrite"
    return "stopped", f"continue with --resume (its checkpoint is at t = {meta['state']['t']:.3f} s)"
