"""MixerLab against LIGGGHTS 3.8 on the same scene, same machine, same run.

For each round and each thread/rank count: MixerLab's `measure` (benchmarks/throughput.py, the
'blade+friction' variant: 1 + 50 warm-up steps, then REPEATS timed runs of STEPS) and then
LIGGGHTS (run_liggghts.peer_rate: `run 51` warm-up, then REPEATS timed `run STEPS`), both
starting from the same cached settled bed, so both time the same stretch of simulated time.
Prints particle-steps/s of each (median of the per-round medians, spread over every timed repeat) and the ratio
MixerLab / LIGGGHTS of the medians.

    python benchmarks/peers/compare.py [--threads 1 2] [--steps 1000] [--repeats 3] [--rounds 1] [--check]

--check also runs MixerLab for as many steps as one LIGGGHTS process and prints its mean speed,
mean azimuthal speed, furthest radius and height next to LIGGGHTS's last thermo row.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import liggghts_deck  # noqa: E402  (puts benchmarks/ on sys.path)
import run_liggghts  # noqa: E402
import throughput  # noqa: E402

WARMUP = 51  # what throughput.measure steps before its timed runs (1 + 50)


def mixerlab_sanity(scene, state, threads: int, steps: int) -> dict:
    """Mean |v|, mean v_theta, r_max, z_max of MixerLab's bed after `steps` with the blade turning."""
    import numpy as np

    from mixerlab import Simulator

    sim = Simulator(scene, threads=threads)
    arrays, meta = state
    sim.load_state(arrays, dict(meta, rpm=100.0))
    sim.step(steps)
    f = sim.frame()
    sim.close()
    r = np.hypot(f.x[:, 0], f.x[:, 1])
    v_theta = (f.x[:, 0] * f.v[:, 1] - f.x[:, 1] * f.v[:, 0]) / np.maximum(r, 1e-12)
    return {"steps": steps, "vmean": float(np.linalg.norm(f.v, axis=1).mean()), "vtheta": float(v_theta.mean()),
            "rmax": float(r.max()), "zmax": float(f.x[:, 2].max()), "n": int(f.x.shape[0])}


def summary(rounds: list[tuple]) -> tuple[float, str]:
    """Median of the per-round medians, and the spread min-max over every timed repeat."""
    lo, hi = min(r[1] for r in rounds), max(r[2] for r in rounds)
    return statistics.median(r[0] for r in rounds), f"{lo / 1e6:.2f}-{hi / 1e6:.2f}"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="MixerLab threads = LIGGGHTS ranks")
    ap.add_argument("--steps", type=int, default=1000, help="steps per timed repeat (both codes)")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats per process (both codes)")
    ap.add_argument("--rounds", type=int, default=1, help="interleaved rounds (MixerLab, LIGGGHTS, MixerLab, ...)")
    ap.add_argument("--mesh-edge", type=float, default=0.0, help="LIGGGHTS blade mesh: subdivide to edges <= this [m]")
    ap.add_argument("--workdir", default=str(liggghts_deck.DEFAULT_WORKDIR))
    ap.add_argument("--check", action="store_true", help="also compare the bed state after the LIGGGHTS run length")
    args = ap.parse_args(argv)

    import taichi as ti

    scene, state = liggghts_deck.bench_state()
    variant = throughput.variants(scene)["blade+friction"]
    version = run_liggghts.version()
    print(f"{scene.n} particles, dt {scene.time_step() * 1e6:.1f} us, blade at {scene.rpm:g} rpm; "
          f"{args.rounds} round(s) x {args.repeats} repeats x {args.steps} steps after {WARMUP} warm-up steps")
    print(f"MixerLab: taichi {'.'.join(map(str, ti.__version__))}, float32, threads = ti cpu_max_num_threads")
    print(f"LIGGGHTS: {version}")
    print(f"nproc {os.cpu_count()}, {time.strftime('%Y-%m-%d %H:%M %Z')}, load average at start {os.getloadavg()[0]:.1f}\n")

    mix = {n: [] for n in args.threads}
    lig = {n: [] for n in args.threads}
    last = {}
    for rnd in range(args.rounds):
        for n in args.threads:
            m = throughput.measure(variant, state, n, args.steps, args.repeats)
            mix[n].append((m["median"], m["min"], m["max"]))
            lr = run_liggghts.peer_rate(n, args.steps, Path(args.workdir) / f"np{n}", args.repeats, WARMUP,
                                            args.mesh_edge)
            lig[n].append((lr["rate"], lr["min"], lr["max"]))
            last[n] = (m, lr)
            print(f"  round {rnd + 1}, {n} thread(s)/rank(s): MixerLab {m['median'] / 1e6:.2f} "
                  f"(first call {m['first_call_s']:.1f} s), LIGGGHTS {lr['rate'] / 1e6:.2f} M p-steps/s, "
                  f"load {os.getloadavg()[0]:.1f}", flush=True)

    print()
    header = (f"{'threads/ranks':>13} {'MixerLab M p-steps/s':>20} {'spread':>11} {'LIGGGHTS M p-steps/s':>20} "
              f"{'spread':>11} {'ratio':>6}")
    print(header)
    print("-" * len(header))
    for n in args.threads:
        (a, sa), (b, sb) = summary(mix[n]), summary(lig[n])
        print(f"{n:>13} {a / 1e6:>20.2f} {sa:>11} {b / 1e6:>20.2f} {sb:>11} {a / b:>6.2f}")
    print()
    for n in args.threads:
        m, lr = last[n]
        phases = ", ".join(f"{k} {100 * v:.0f}%" for k, v in sorted(m["phases"].items(), key=lambda kv: -kv[1]))
        print(f"{n}: MixerLab phases: {phases}; contacts/particle {m['contacts_per_particle']:.2f}, "
              f"rebuild every {m['rebuild_every']:.1f} steps")
        print(f"{n}: LIGGGHTS sections: {run_liggghts.sections_line(lr)}; {run_liggghts.sanity(lr)}")
    print(f"\nLIGGGHTS command: {last[args.threads[-1]][1]['command']} (in {args.workdir}/npN)")

    if args.check:
        n = args.threads[-1]
        lr = last[n][1]
        steps = WARMUP + args.repeats * args.steps
        s = mixerlab_sanity(variant, state, n, steps)
        t = {k[2:] if k.startswith("c_") else k: v for k, v in lr["thermo"][-1].items()}
        print(f"\nstate after {steps} steps     {'mean |v| m/s':>12} {'mean v_theta':>12} {'r_max mm':>9} {'z_max mm':>9} {'particles':>9}")
        print(f"  MixerLab ({n} threads)  {s['vmean']:>12.4f} {s['vtheta']:>+12.4f} {1e3 * s['rmax']:>9.2f} "
              f"{1e3 * s['zmax']:>9.2f} {s['n']:>9}")
        print(f"  LIGGGHTS ({n} ranks)    {t['vmean']:>12.4f} {t['vtheta']:>+12.4f} {1e3 * t['rmax']:>9.2f} "
              f"{1e3 * t['zmax']:>9.2f} {lr['atoms']:>9}")


if __name__ == "__main__":
    main()
