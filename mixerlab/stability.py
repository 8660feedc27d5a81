"""The hard-case suite: run a scene through an rpm schedule and report whether it stayed stable.

Every case ends one of three ways: "stable" (no guard tripped), "stopped" (a guard stopped it with
a diagnosis) or "refused" (the scene was rejected before the first step). The same runner serves
the tests (tests/test_hard_cases.py) and the table in docs/STABILITY.md (benchmarks/stability.py).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import Config, ConfigError
from .guards import EnergyBudget
from .simulator import SimulationError, Simulator


HARD = Path(__file__).resolve().parent.parent / "presets" / "hard"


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


def protocol_schedule(config: Config) -> list[tuple[float, float]]:
    """(duration [s], rpm) stages: settle at rest, spin up, run."""
    rpm = config.impeller.rpm
    pro = config.protocol
    spin_up = pro.spinup_duration_s(rpm)  # the ramp, if any, is run at full speed here
    return [(pro.settle_s, 0.0), (spin_up, rpm), (pro.run_s, rpm)]


def bed_height(x: np.ndarray, radius: np.ndarray) -> float:
    """Settled bed height [m]: the 99th percentile of the particles' tops."""
    return float(np.percentile(x[:, 2] + radius, 99))


def run_case(name: str, config: Config, schedule: list[tuple[float, float]] | None = None,
             check_interval_s: float = 0.01) -> CaseResult:
    """Run `config` through `schedule` (default: its protocol), checking the guards as it goes."""
    start = time.perf_counter()
    try:
        sim = Simulator(config)
    except ConfigError as exc:
        return CaseResult(name, "refused", str(exc))
    budget = EnergyBudget(sim, config.guards.energy_tolerance)
    worst = {"overlap": 0.0, "speed": 0.0, "ke": 0.0}
    height = math.nan
    outcome, message = "stable", "no guard tripped"
    chunk = max(1, round(check_interval_s / sim.dt))
    try:
        for stage, (duration, rpm) in enumerate(schedule or protocol_schedule(config)):
            sim.set_rpm(rpm)
            remaining = round(duration / sim.dt)
            while remaining > 0:
                n = min(chunk, remaining)
                sim.step(n)
                remaining -= n
                d = sim.diagnostics()
                worst["overlap"] = max(worst["overlap"], d["max_overlap"])
                worst["ke"] = max(worst["ke"], d["kinetic_energy"])
                worst["speed"] = max(worst["speed"], float(np.sqrt((sim.frame().v ** 2).sum(1)).max()))
                budget.check()
            if stage == 0 and rpm == 0.0:
                f = sim.frame()
                height = bed_height(f.x, f.radius)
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
                      max(worst["overlap"], d["max_overlap"]), worst["speed"], worst["ke"], d["kinetic_energy"],
                      d["impeller_work"], escaped, height, levitating)


def schedule_for(name: str, config: Config) -> list[tuple[float, float]]:
    """The rpm-jump case goes 0 -> 500 -> 0 rpm mid-run; the others follow their protocol."""
    if name == "rpm-jump":
        return [(config.protocol.settle_s, 0.0), (0.3, 500.0), (0.3, 0.0)]
    return protocol_schedule(config)


def run_named(name: str) -> CaseResult:
    """Run presets/hard/<name>.toml; a preset that does not validate is a refused case."""
    try:
        config = Config.from_toml(HARD / f"{name}.toml")
    except ConfigError as exc:
        return CaseResult(name, "refused", str(exc))
    return run_case(name, config, schedule_for(name, config))
