"""Settled-bed cache: the simulator state at the end of the settle stage, reused by later runs.

Settling the paper's bed takes hours, and it does not depend on the impeller speed, direction,
colouring, run length or output. A settled bed is stored as `<directory>/<fingerprint>.h5` (an
atomic checkpoint: Simulator.save_state arrays and meta, plus the observables of that instant);
a later run whose fill and physics give the same fingerprint loads it with Simulator.load_state
and continues bit for bit as if it had settled the bed itself.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mixerlab.settings.config import Config
from mixerlab.io import load_checkpoint, save_checkpoint
from mixerlab.io.provenance import digest, mesh_digest

if TYPE_CHECKING:
    from mixerlab.engine.simulator import Simulator

DEFAULT_DIRECTORY = Path(".cache/beds")


def bed_fingerprint(config: Config) -> str:
    """Fingerprint of what shapes the settled bed: shell, impeller geometry (the blade blocks the
    fill), a mesh impeller's file, particles, materials, numerics except the thread count, gravity,
    seed, settle time and the MixerLab version. The impeller's rpm and direction are left out: it rests while settling."""
    from mixerlab import __version__

    c = config.to_dict()
    impeller = {k: v for k, v in c["impeller"].items() if k not in ("rpm", "direction")}
    numerics = {k: v for k, v in c["numerics"].items() if k != "threads"}
    return digest({"version": __version__, "shell": c["shell"], "impeller": impeller, "particles": c["particles"],
                   "material": c["material"], "numerics": numerics, "gravity_m_s2": c["gravity_m_s2"],
                   "seed": c["seed"], "settle_s": c["protocol"]["settle_s"], "mesh": mesh_digest(config)})


@dataclass(frozen=True)
class SettledBed:
    """A cached bed: Simulator.save_state (arrays, state) and the frame observables at that instant."""

    arrays: dict[str, np.ndarray]
    state: dict
    observables: dict[str, float]

    def restore(self, sim: Simulator) -> None:
        """Put the settled state into a Simulator freshly built from the same config."""
        sim.load_state(self.arrays, self.state)


def bed_path(directory: str | Path, config: Config) -> Path:
    """Where the settled bed of config lives in the cache directory."""
    return Path(directory) / f"{bed_fingerprint(config)}.h5"


def load_bed(directory: str | Path, config: Config) -> SettledBed | None:
    """The cached bed of config, or None if there is none (or the file is unreadable or foreign)."""
    path = bed_path(directory, config)
    if not path.is_file():
        return None
    try:
        arrays, meta = load_checkpoint(path)
    except (OSError, ValueError, KeyError):
        return None
    if meta.get("fingerprint") != bed_fingerprint(config):
        return None
    return SettledBed(arrays=arrays, state=meta["state"], observables=meta["observables"])


def save_bed(directory: str | Path, config: Config, sim: Simulator, observables: dict[str, float]) -> Path:
    """Store sim's current (settled) state for config, atomically; returns the file's path."""
    path = bed_path(directory, config)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays, state = sim.save_state()
    save_checkpoint(path, arrays, {"fingerprint": bed_fingerprint(config), "state": state,
                                   "observables": dict(observables)})
    return path
