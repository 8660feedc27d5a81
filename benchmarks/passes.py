"""Where a step's time goes, pass by pass, on the settled 35 000-particle bed of throughput.py.

The step kernel (kernels/step.py) is two passes over the particles; this launches each piece of
them as its own kernel on the same state and times it (median of repeats after a warm-up, with
ti.sync before each clock stop), plus a neighbour rebuild:

    pairs      first pass: each pair of the half lists once (contacts.pair_sum)
    reverse    second pass, the pairs where the particle is the partner (contacts.reverse_sum)
    walls      second pass, floor, shell and blade (walls.wall_sum)
    integrate  second pass, the move and the guards (integrate.advance, with dt = 0: the state stays)
    step       Simulator.step(1): the step kernel, the status read and a rebuild when due
    rebuild    binning, half lists with history carried over, reverse lists

    python benchmarks/passes.py [--threads 1 2] [--launches 100] [--repeats 5]
"""

import argparse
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
    for i in range(s.x.shape[0]):
        f, c, worst, touching = pair_sum(i, m, s, cur, dt)
        s.force[i] = f
        s.torque[i] = c


@ti.kernel
def reverse_only(s: ti.template()):
    for i in range(s.x.shape[0]):
        f, c = reverse_sum(i, s)
        s.force[i] += f
        s.torque[i] += c


@ti.kernel
def walls_only(m: ti.template(), s: ti.template(), dt: float, spin: float, cos_a: float, sin_a: float):
    for i in range(s.x.shape[0]):
        f, t, worst, power, moment = wall_sum(i, m, s, dt, spin, cos_a, sin_a)
        s.force[i] += f
        s.torque[i] += t


def timed(launch, launches: int, repeats: int) -> float:
    """Median wall time of one launch [ms]."""
    launch()
    ti.sync()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(launches):
            launch()
        ti.sync()
        times.append((time.perf_counter() - start) / launches * 1e3)
    return statistics.median(times)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--launches", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    scene = throughput.bench_scene(35000)
    arrays, meta = throughput.settled_state(scene, 0.4, max(args.threads))
    print(f"\n{scene.n} particles, settled bed, blade at 100 rpm; ms per launch (median of {args.repeats} x "
          f"{args.launches})\n")
    names = ("pairs", "reverse", "walls", "integrate", "step", "rebuild")
    print(f"{'threads':>7} " + " ".join(f"{n:>9}" for n in names))
    for threads in args.threads:
        sim = Simulator(scene, threads=threads)
        sim.load_state(arrays, dict(meta, rpm=100.0))
        md, s = sim.model, sim.state
        dt, spin, cos_a, sin_a = sim.impeller_args()
        limit = sim.speed_limit()
        rows = [
            timed(lambda: pairs_only(md, s, sim.list_buffer, dt), args.launches, args.repeats),
            timed(lambda: reverse_only(s), args.launches, args.repeats),
            timed(lambda: walls_only(md, s, dt, spin, cos_a, sin_a), args.launches, args.repeats),
            timed(lambda: kernels_step.integrate(md, s, 0.0, limit), args.launches, args.repeats),
            timed(lambda: sim.step(1), args.launches, args.repeats),
            timed(sim.rebuild_lists, max(5, args.launches // 10), args.repeats),
        ]
        print(f"{threads:>7} " + " ".join(f"{r:>9.3f}" for r in rows), flush=True)
        sim.close()


if __name__ == "__main__":
    main()
