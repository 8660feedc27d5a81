"""Build and first-step time of successive Simulators of one scene (compile time apart from stepping).

Taichi compiles a kernel for the fields it is given; engine/pool.py keeps a closed Simulator's fields
for the next one of the same shapes. Three Simulators of the smoke scene are built one after the
other as `sim = Simulator(scene)` (each while the previous one still exists, so the third is the
first that can take kept fields), for the box blade and the same blade as a mesh; then, the third
closed, a fourth of the scene less 25 particles (another count, the same field capacity: it takes
the third's fields). Prints build time, first step and 100 more steps (ti.sync before each clock stop).

    .venv/bin/python benchmarks/compile_time.py
"""
import time
from pathlib import Path

import taichi as ti

from mixerlab import Scene, Simulator
from mixerlab.model.geometry import MeshImpeller
from mixerlab.model.mesh import ImpellerMesh
from mixerlab.settings.config import Config

SMOKE = Path(__file__).resolve().parent.parent / "presets" / "smoke.toml"


def main() -> None:
    scene = Scene.from_config(Config.from_toml(SMOKE))
    mesh = scene.replace(impeller=MeshImpeller(ImpellerMesh.from_trimesh(scene.impeller.mesh()), "Blade.mesh"))
    print(f"{'impeller':<8} {'Simulator':>9} {'build s':>8} {'first step s':>12} {'100 steps s':>11}")
    for name, sc in (("box", scene), ("mesh", mesh)):
        sim = None
        fewer = sc.first(sc.n - 25)
        for k, built in enumerate((sc, sc, sc, fewer)):
            if built is fewer:
                sim.close()
            t0 = time.perf_counter()
            sim = Simulator(built)
            t1 = time.perf_counter()
            sim.step(1)
            ti.sync()
            t2 = time.perf_counter()
            sim.step(100)
            ti.sync()
            t3 = time.perf_counter()
            print(f"{name:<8} {f'{k + 1} ({built.n})':>9} {t1 - t0:>8.2f} {t2 - t1:>12.2f} {t3 - t2:>11.3f}", flush=True)


if __name__ == "__main__":
    main()
