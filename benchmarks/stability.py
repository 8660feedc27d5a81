"""The hard-case suite as a table (docs/STABILITY.md), plus the cost of the guards.

    python benchmarks/stability.py [--cases NAME ...] [--guard-cost]

Each case in presets/hard/ runs through its protocol (rpm-jump through 0 -> 500 -> 0 rpm) and
ends stable, stopped by a guard with a diagnosis, or refused before the first step.
"""
from __future__ import annotations

import argparse
import statistics
import time

import taichi as ti

from mixerlab import Config, Simulator
from mixerlab.model.scene import Scene
from mixerlab.settings.presets import HARD_DIR as HARD
from mixerlab.studies.stability import run_named


def guard_cost(steps: int = 2000, repeats: int = 3) -> tuple[float, float]:
    """Steps per second of the long-run case's settled bed with the guards compiled in and out."""
    config = Config.from_toml(HARD / "long-run.toml")
    scene = Scene.from_config(config)
    rates = {}
    for guards in (True, False):
        sim = Simulator(scene.replace(guards=guards, rpm=config.impeller.rpm))
        sim.step(200)
        samples = []
        for _ in range(repeats):
            start = time.perf_counter()
            sim.step(steps)
            ti.sync()
            samples.append(steps / (time.perf_counter() - start))
        rates[guards] = statistics.median(samples)
    return rates[True], rates[False]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="+", default=sorted(p.stem for p in HARD.glob("*.toml")))
    ap.add_argument("--guard-cost", action="store_true")
    args = ap.parse_args(argv)
    print("| case | outcome | N | simulated s | max overlap / d | max speed m/s | max KE J | impeller work J | "
          "escaped | levitating | wall s | diagnosis |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.cases:
        r = run_named(name)
        lev = f"{100 * r.levitating:.2f} %" if r.levitating == r.levitating else "-"
        print(f"| {r.name} | {r.outcome} | {r.particles} | {r.simulated_s:.3f} | {100 * r.max_overlap:.2f} % | "
              f"{r.max_speed:.3f} | {r.max_kinetic_energy:.3g} | {r.impeller_work:.3g} | {r.escaped} | {lev} | "
              f"{r.wall_s:.0f} | {r.message} |", flush=True)
    if args.guard_cost:
        on, off = guard_cost()
        print(f"\nguards on: {on:.0f} steps/s, off: {off:.0f} steps/s, cost {100 * (off - on) / off:.1f} %")


if __name__ == "__main__":
    main()
