"""The hard-case suite: run a scene through an rpm schedule and report whether it stayed stable.

Every case ends one of three ways: "stable" (no guard tripped), "stopped" (a guard stopped it with
a diagnosis) or "refused" (the scene was rejected before the first step). The same runner serves
the tests (tests/test_hard_cases.py) and the table in docs/STABILITY.md (benchmarks/stability.py).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from mixerlab.settings.config import Config, ConfigError
from mixerlab.engine.guards import EnergyBudget
from mixerlab.engine.simulator import SimulationError, Simulator
from mixerlab.protocol import Protocol
from mixerlab.settings.presets import HARD_DIR




@dataclass(frozen=True)
class CaseResult:
    """What a hard case did. Overlaps are over the contact diameter; speeds [m/s] and energies [J]
    are sampled every check interval; levitating is the fraction of particles higher than the
    settled bed plus 5 mean diameters at the end."""

    name: str
    outcome: str
    message: str
    particles: int = 0
    steps: int = 0
    simulated_s: float = 0.0
    wall_s: float = 0.0
    max_overlap: float = 0.0
    max_speed: float = 0.0
    max_kinetic_energy: float = 0.0
    final_kinetic_energy: float = 0.0
    impeller_work: float = 0.0
    escaped: int = 0
    bed_height_m: float = math.nan
    levitating: float = math.nan


def bed_height(x: np.ndarray, radius: np.ndarray) -> float:
    """Settled bed height [m]: the 99th percentile of the particles' tops."""
    return float(np.percentile(x[:, 2] + radius, 99))


class _Watch:
    """The running worst overlap, speed and kinetic energy, and the energy budget, checked between chunks."""

    def __init__(self, sim: Simulator, config: Config):
        self.sim = sim
        self.budget = EnergyBudget(sim, config.guards.energy_tolerance)
        self.overlap = self.speed = self.ke = 0.0

    def check(self) -> None:
        d = self.sim.diagnostics()
        self.overlap = max(self.overlap, d["max_overlap"])
        self.ke = max(self.ke, d["kinetic_energy"])
        self.speed = max(self.speed, float(np.sqrt((self.sim.frame().v ** 2).sum(1)).max()))
        self.budget.check()


def _follow_protocol(sim: Simulator, config: Config, watch: _Watch, chunk: int) -> float:
    """Step through the config's own Protocol; the bed height [m] at the end of settling (nan without)."""
    protocol = Protocol(config, sim)
    protocol.begin()
    height = math.nan
    while not protocol.done:
        step = protocol.advance(chunk)
        watch.check()
        if step == protocol.schedule.settle_end:
            f = sim.frame()
            height = bed_height(f.x, f.radius)
    return height


def _follow_stages(sim: Simulator, stages: list[tuple[float, float]], watch: _Watch, chunk: int) -> float:
    """Step through (duration [s], rpm) stages; the bed height [m] after a first stage at rest."""
    height = math.nan
    for k, (duration, rpm) in enumerate(stages):
        sim.set_rpm(rpm)
        remaining = round(duration / sim.dt)
        while remaining > 0:
            n = min(chunk, remaining)
            sim.step(n)
            remaining -= n
            watch.check()
        if k == 0 and rpm == 0.0:
            f = sim.frame()
            height = bed_height(f.x, f.radius)
    return height


def run_case(name: str, config: Config, stages: list[tuple[float, float]] | None = None,
             check_interval_s: float = 0.01) -> CaseResult:
    """Run `config` through its Protocol (or through explicit (duration [s], rpm) stages), checking
    the guards every check_interval_s of simulated time."""
    start = time.perf_counter()
    try:
        sim = Simulator(config)
    except ConfigError as exc:
        return CaseResult(name, "refused", str(exc))
    watch = _Watch(sim, config)
    height = math.nan
    outcome, message = "stable", "no guard tripped"
    chunk = max(1, round(check_interval_s / sim.dt))
    try:
        if stages is None:
            height = _follow_protocol(sim, config, watch, chunk)
        else:
            height = _follow_stages(sim, stages, watch, chunk)
    except SimulationError as exc:
        outcome, message = "stopped", str(exc)
    f = sim.frame()
    d = sim.diagnostics()
    shell = sim.scene.shell
    escaped = 0
    if shell is not None:
        escaped = int(np.sum((np.hypot(f.x[:, 0], f.x[:, 1]) > shell.radius) | (f.x[:, 2] < 0) | (f.x[:, 2] > shell.height)))
    levitating = float(np.mean(f.x[:, 2] > height + 5 * 2 * f.radius.mean())) if math.isfinite(height) else math.nan
    return CaseResult(name, outcome, message, sim.scene.n, sim.steps, sim.t, time.perf_counter() - start,
                      max(watch.overlap, d["max_overlap"]), watch.speed, watch.ke, d["kinetic_energy"],
                      d["impeller_work"], escaped, height, levitating)


def stages_for(name: str, config: Config) -> list[tuple[float, float]] | None:
    """The rpm-jump case goes 0 -> 500 -> 0 rpm mid-run; the others follow their protocol (None)."""
    if name == "rpm-jump":
        return [(config.protocol.settle_s, 0.0), (0.3, 500.0), (0.3, 0.0)]
    return None


def run_named(name: str) -> CaseResult:
    """Run presets/hard/<name>.toml; a preset that does not validate is a refused case."""
    try:
        config = Config.from_toml(HARD_DIR / f"{name}.toml")
    except ConfigError as exc:
        return CaseResult(name, "refused", str(exc))
    return run_case(name, config, stages_for(name, config))
