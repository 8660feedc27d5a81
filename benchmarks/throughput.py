"""Throughput of the DEM step on a settled bed with the blade turning.

Scene (issue 2): about 35 000 particles of 1.45-1.55 mm, 2500 kg/m^3, k = 1000 N/m, e = 0.9,
mu = 0.4, dt = 9 us, in a 75 mm-diameter shell with the 2-arm blade at 100 rpm. The bed is filled,
settled once (impeller at rest) and cached under .cache/; later runs start from the cache.

Prints, for each thread count and scene variant: compile (first call) time, particle-steps per
second (median and spread over repeats, after a warm-up of 50 steps, with ti.sync before each
clock stop) and the time per phase. Every repeat restarts from the state saved after the warm-up,
so each times the same stretch of the same run and the spread is the machine's noise.

    python benchmarks/throughput.py [--particles 35000] [--steps 400] [--repeats 5] [--threads 1 2]
        [--variants ...] [--renumber]
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import statistics
import time
from pathlib import Path

import numpy as np
import taichi as ti
from taichi.lang.util import to_numpy_type

from mixerlab import Scene, Simulator
from mixerlab.settings.config import Config, GuardsConfig, ParticlesConfig, ShellConfig
from mixerlab.io import load_checkpoint, save_checkpoint
from mixerlab.model.geometry import Blade, MeshImpeller
from mixerlab.model.mesh import ImpellerMesh

CACHE = Path(__file__).resolve().parent.parent / ".cache" / "bench"
DT = 9e-6
RADIUS, PARTICLES = 0.0375, 35000  # [m] the shell of the 35 000-particle bed


def bench_scene(particles: int) -> Scene:
    """The bed of `particles` in a shell of radius 37.5 mm sqrt(particles / 35 000), 80 mm tall: the
    same depth (about 23 mm) at every size; the blade's tip 2 mm from the wall. A speed bench, not a
    physics run: the blade starts at 100 rpm from rest, and at 130 000 particles (R = 72 mm, tip 0.76 m/s)
    a sphere pinched in the 2 mm wall gap overlapped 10 % 162 steps after it started and 15 % after 254
    (2026-12-24), so the overlap guard is at its highest allowed limit (50 %); the guards still run
    (their cost is part of the step)."""
    radius = RADIUS * (particles / PARTICLES) ** 0.5
    config = Config(shell=ShellConfig(radius_m=radius, height_m=0.08), particles=ParticlesConfig(count=particles),
                    guards=GuardsConfig(max_overlap_fraction=0.5))
    return Scene.from_config(config).replace(dt=DT, rpm=100.0)


def settled_state(scene: Scene, settle_s: float, threads: int, arch: str = "cpu") -> tuple[dict, dict]:
    """State of the bed after `settle_s` [s] with the impeller at rest (cached on disk, whichever arch settled it)."""
    key = hashlib.sha1(json.dumps([scene.n, settle_s, DT, float(scene.x.sum())]).encode()).hexdigest()[:12]
    path = CACHE / f"bed-{scene.n}-{key}.h5"
    if path.exists():
        return load_checkpoint(path)
    print(f"settling {scene.n} particles for {settle_s} s (once; cached in {path}) ...", flush=True)
    sim = Simulator(scene.replace(rpm=0.0), arch=arch, threads=threads)
    sim.step(int(round(settle_s / DT)))
    arrays, meta = sim.save_state()
    sim.close()
    CACHE.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, arrays, meta)
    return arrays, meta


def mesh_of(blade: Blade) -> MeshImpeller:
    """The same blade as a closed triangle mesh (12 triangles a plate)."""
    return MeshImpeller(ImpellerMesh.from_trimesh(blade.mesh()), "Blade.mesh")


def variants(scene: Scene) -> dict[str, Scene]:
    """The full scene and what it costs to model less."""
    frictionless = dataclasses.replace(scene.particle_particle, friction=0.0)
    return {
        "blade+friction": scene,
        "no impeller": scene.replace(impeller=None),
        "mesh blade+friction": scene.replace(impeller=mesh_of(scene.impeller)),
        "frictionless": scene.replace(particle_particle=frictionless,
                                      particle_wall=dataclasses.replace(scene.particle_wall, friction=0.0)),
    }


def field_bytes(sim: Simulator) -> int:
    """Bytes of the Taichi fields a Simulator allocated (Model and State, with a mesh impeller's)."""
    total = 0
    bundles = [sim.model, sim.state] + [b.mesh for b in (sim.model, sim.state) if hasattr(b, "mesh")]
    for bundle in bundles:
        for field in vars(bundle).values():
            if isinstance(field, ti.Field):
                itemsize = np.dtype(to_numpy_type(field.dtype)).itemsize
                total += int(np.prod(field.shape, dtype=np.int64)) * getattr(field, "n", 1) * getattr(field, "m", 1) * itemsize
    return total


def measure(scene: Scene, state: tuple[dict, dict], threads: int, steps: int, repeats: int, arch: str = "cpu",
            renumber: bool = False) -> dict:
    """With `renumber`, the loaded bed is re-sorted by the running code's Simulator._reorder key first
    (the cache holds it in the order it was settled in, kept until the first re-sort of the run)."""
    sim = Simulator(scene, arch=arch, threads=threads)
    arrays, meta = state
    if not scene.friction:
        arrays = dict(arrays, xi=np.zeros((2, 1, 1, 3), arrays["xi"].dtype),
                      xi_wall=np.zeros((1, 1, 3), arrays["xi_wall"].dtype))
    sim.load_state(arrays, dict(meta, rpm=100.0))
    if renumber:
        sim._reorder()
        sim.rebuild_lists()
    start = time.perf_counter()
    sim.step(1)
    ti.sync()
    first = time.perf_counter() - start
    sim.step(50)  # warm-up: the blade gets going
    warm = sim.save_state()
    sim._reorder()  # warm-up: the periodic re-sort's field copies compile now, not in a timed repeat; the
    sim.rebuild_lists()  # repeats start from `warm`, in the order it was saved in
    rates, phases = [], {}
    for _ in range(repeats):  # each repeat times the same stretch of the same run
        sim.load_state(*warm)
        start = time.perf_counter()
        sim.step(steps)
        ti.sync()
        rates.append(scene.n * steps / (time.perf_counter() - start))
    sim.step(1, timings={})  # compiles the profile's kernels
    sim.step(steps, timings=phases)
    total = sum(phases.values())
    d = sim.diagnostics()
    size = field_bytes(sim)
    sim.close()
    return {"first_call_s": first, "median": statistics.median(rates), "min": min(rates), "max": max(rates),
            "rates": rates, "phases": {k: v / total for k, v in phases.items()},
            "contacts_per_particle": 2 * d["contacts"] / scene.n, "rebuild_every": sim.steps / max(d["rebuilds"], 1),
            "bytes_per_particle": size / scene.n}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--particles", type=int, default=35000)
    ap.add_argument("--steps", type=int, default=400, help="steps per timed repeat")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--settle-s", type=float, default=0.4)
    ap.add_argument("--variants", nargs="+", default=None, help="subset of scene variants")
    ap.add_argument("--renumber", action="store_true", help="re-sort the cached bed by the running code's key first")
    args = ap.parse_args(argv)
    scene = bench_scene(args.particles)
    state = settled_state(scene, args.settle_s, max(args.threads))
    print(f"\n{scene.n} particles, dt = {DT * 1e6:.1f} us (t_c/{scene.collision_time() / DT:.1f}), "
          f"blade at 100 rpm, {args.repeats} x {args.steps} steps, taichi {ti.__version__}\n")
    header = (f"{'threads':>7} {'scene':<19} {'first call s':>12} {'M p-steps/s':>11} {'spread':>13} "
              f"{'contacts':>8} {'rebuild':>7}  phases (share of step time)")
    print(header)
    print("-" * len(header))
    for threads in args.threads:
        for name, variant in variants(scene).items():
            if args.variants and name not in args.variants:
                continue
            r = measure(variant, state, threads, args.steps, args.repeats, renumber=args.renumber)
            phases = ", ".join(f"{k} {100 * v:.0f}%" for k, v in sorted(r["phases"].items(), key=lambda kv: -kv[1]))
            print(f"{threads:>7} {name:<19} {r['first_call_s']:>12.2f} {r['median'] / 1e6:>11.2f} "
                  f"{r['min'] / 1e6:>6.2f}-{r['max'] / 1e6:<6.2f} {r['contacts_per_particle']:>8.2f} "
                  f"{r['rebuild_every']:>7.1f}  {phases}", flush=True)


if __name__ == "__main__":
    main()
