"""Where a step's time goes, pass by pass, on the settled bed of throughput.py (35 000 particles unless --particles).

The step kernel (kernels/step.py) is two passes over the particles; this launches each piece of
them as its own kernel on the same state and times it (median of repeats after a warm-up, with
ti.sync before each clock stop), plus a neighbour rebuild:

    pairs      first pass: each pair of the half lists once (contacts.pair_sum)
    reverse    second pass, the pairs where the particle is the partner (contacts.reverse_sum)
    walls      second pass, floor, shell and blade (walls.wall_sum)
    integrate  second pass, the move and the guards (integrate.advance, with dt = 0: the state stays)
    step       Simulator.step(1): the step kernel, the status read and a rebuild when due
    rebuild    binning, half lists with history carried over, reverse lists

--variants times the same state (the settled bed after a 51-step blade warm-up with friction, so
the same contacts in each) under other contact laws, to tell the friction code's cost from its
bed's: "friction" (mu 0.4), "friction-code" (mu 0 between particles and 1e-12 on the walls: the
friction code compiled in, every contact sliding at a tangential force of ~0) and "frictionless".
--clock cpu sums the process's CPU time of all threads instead of the wall clock: on a loaded
machine it counts less of the other processes, and a part whose CPU time grows with the threads
loses to contention (memory, shared cache lines), not to idle threads. --renumber re-sorts the
loaded bed by Simulator._reorder's key first (the bed is cached in the order it was settled in).

    python benchmarks/passes.py [--threads 1 2] [--launches 100] [--repeats 5]
        [--variants friction friction-code frictionless] [--clock wall|cpu] [--renumber]
        [--particles 35000] [--settle-s 0.4]
"""

import argparse
import dataclasses
import statistics
import time

import taichi as ti

import throughput
from mixerlab import Simulator
from mixerlab.kernels import step as kernels_step
from mixerlab.kernels.contacts import pair_sum, reverse_sum
from mixerlab.kernels.walls import wall_sum


@ti.kernel
def pairs_only(m: ti.template(), s: ti.template(), cur: int, dt: float):
    for i in range(m.count[None]):
        f, c, worst, touching = pair_sum(i, m, s, cur, dt)
        s.force[i] = f
        s.torque[i] = c


@ti.kernel
def reverse_only(m: ti.template(), s: ti.template()):
    for i in range(m.count[None]):
        f, c = reverse_sum(i, s)
        s.force[i] += f
        s.torque[i] += c


@ti.kernel
def walls_only(m: ti.template(), s: ti.template(), dt: float, spin: float, cos_a: float, sin_a: float):
    for i in range(m.count[None]):
        f, t, worst, power, moment = wall_sum(i, m, s, dt, spin, cos_a, sin_a)
        s.force[i] += f
        s.torque[i] += t


def timed(launch, launches: int, repeats: int, clock=time.perf_counter) -> float:
    """Median time of one launch [ms] on `clock`."""
    launch()
    ti.sync()
    times = []
    for _ in range(repeats):
        start = clock()
        for _ in range(launches):
            launch()
        ti.sync()
        times.append((clock() - start) / launches * 1e3)
    return statistics.median(times)


def contact_laws(scene) -> dict:
    """The scene under the contact laws of --variants (see the module docstring)."""
    pp, pw = scene.particle_particle, scene.particle_wall
    return {"friction": scene,
            "friction-code": scene.replace(particle_particle=dataclasses.replace(pp, friction=0.0),
                                           particle_wall=dataclasses.replace(pw, friction=1e-12)),
            "frictionless": scene.replace(particle_particle=dataclasses.replace(pp, friction=0.0),
                                          particle_wall=dataclasses.replace(pw, friction=0.0))}


def shared_state(scene, arrays: dict, meta: dict, threads: int) -> tuple[dict, dict]:
    """The settled bed after 51 steps with the blade and friction: one state for every variant."""
    sim = Simulator(scene, threads=threads)
    sim.load_state(arrays, dict(meta, rpm=100.0))
    sim.step(51)
    state = sim.save_state()
    sim.close()
    return state


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--launches", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--variants", nargs="+", choices=("friction", "friction-code", "frictionless"))
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall")
    ap.add_argument("--renumber", action="store_true")
    ap.add_argument("--particles", type=int, default=35000)
    ap.add_argument("--settle-s", type=float, default=0.4)
    args = ap.parse_args(argv)
    scene = throughput.bench_scene(args.particles)
    arrays, meta = throughput.settled_state(scene, args.settle_s, max(args.threads))
    clock = time.process_time if args.clock == "cpu" else time.perf_counter
    runs = [("settled", scene)]
    if args.variants:
        arrays, meta = shared_state(scene, arrays, meta, max(args.threads))
        runs = [(name, law) for name, law in contact_laws(scene).items() if name in args.variants]
    print(f"\n{scene.n} particles, settled bed, blade at 100 rpm; {args.clock} ms per launch (median of "
          f"{args.repeats} x {args.launches})\n")
    names = ("pairs", "reverse", "walls", "integrate", "step", "rebuild")
    print(f"{'threads':>7} {'variant':<13} {'contacts':>8} " + " ".join(f"{n:>9}" for n in names))
    for threads, (variant, law) in ((t, r) for t in args.threads for r in runs):
        sim = Simulator(law, threads=threads)
        if law.friction:
            sim.load_state(arrays, dict(meta, rpm=100.0))
        else:
            sim.load_state(dict(arrays, xi=arrays["xi"][:, :1, :1], xi_wall=arrays["xi_wall"][:1, :1]), dict(meta, rpm=100.0))
        if args.renumber:
            sim._reorder()
            sim.rebuild_lists()
        md, s = sim.model, sim.state
        dt, spin, cos_a, sin_a = sim.impeller_args()
        limit = sim.speed_limit()
        rows = [
            timed(lambda: pairs_only(md, s, sim.list_buffer, dt), args.launches, args.repeats, clock),
            timed(lambda: reverse_only(md, s), args.launches, args.repeats, clock),
            timed(lambda: walls_only(md, s, dt, spin, cos_a, sin_a), args.launches, args.repeats, clock),
            timed(lambda: kernels_step.integrate(md, s, 0.0, limit), args.launches, args.repeats, clock),
        ]
        sim.forces()  # the contacts of this state (forces() steps no time)
        contacts = 2 * sim.diagnostics()["contacts"] / law.n  # touching partners a particle, at this state
        rows += [timed(lambda: sim.step(1), args.launches, args.repeats, clock),
                 timed(sim.rebuild_lists, max(5, args.launches // 10), args.repeats, clock)]
        print(f"{threads:>7} {variant:<13} {contacts:>8.2f} " + " ".join(f"{r:>9.3f}" for r in rows), flush=True)
        sim.close()


if __name__ == "__main__":
    main()
