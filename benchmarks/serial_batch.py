"""Small scenes on one thread: one launch a step against up to SERIAL_BATCH steps a launch.

A scene under SERIAL_BELOW particles on one thread runs every loop on the calling thread, where
the launch itself (Taichi's argument handling in Python) costs more than the step's work. The
simulator runs such a scene up to SERIAL_BATCH steps a launch (kernels/step.serial_steps);
setting the batch to 1 gives one launch a step with the same arithmetic. For each hard-case
scene of presets/hard/ named, and the smoke preset, prints microseconds a step (median and spread
over the repeats, after a warm-up, ti.sync before each clock stop) with batches of 1 and of the
default, alternating, and the first call apart.

    .venv/bin/python benchmarks/serial_batch.py [--steps 3000] [--repeats 3]
"""
import argparse
import statistics
import time
from pathlib import Path

import taichi as ti

from mixerlab import Scene, Simulator
from mixerlab.engine import simulator
from mixerlab.settings.config import Config

PRESETS = Path(__file__).resolve().parent.parent / "presets"
SCENES = {"long-run (hard case)": PRESETS / "hard" / "long-run.toml", "smoke": PRESETS / "smoke.toml"}


def per_step_us(scene: Scene, batch: int, steps: int) -> tuple[float, float]:
    """(first call [s], microseconds a step over `steps` after a 200-step warm-up) with SERIAL_BATCH = batch."""
    simulator.SERIAL_BATCH = batch
    sim = Simulator(scene, threads=1)
    assert sim.serial, "the scene is not serial: nothing to batch"
    start = time.perf_counter()
    sim.step(1)
    ti.sync()
    first = time.perf_counter() - start
    sim.step(200)
    ti.sync()
    start = time.perf_counter()
    sim.step(steps)
    ti.sync()
    us = 1e6 * (time.perf_counter() - start) / steps
    sim.close()
    return first, us


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    default = simulator.SERIAL_BATCH
    print(f"{'scene':<22} {'particles':>9} {'steps a launch':>14} {'first call s':>12} {'us a step':>9} {'spread':>11}")
    for name, path in SCENES.items():
        scene = Scene.from_config(Config.from_toml(path))
        rows = {1: [], default: []}
        firsts = {}
        for _ in range(args.repeats):
            for batch in rows:
                firsts[batch], us = per_step_us(scene, batch, args.steps)
                rows[batch].append(us)
        for batch, values in rows.items():
            print(f"{name:<22} {scene.n:>9d} {batch:>14d} {firsts[batch]:>12.2f} {statistics.median(values):>9.0f} "
                  f"{min(values):>5.0f}-{max(values):<5.0f}", flush=True)
    simulator.SERIAL_BATCH = default


if __name__ == "__main__":
    main()
