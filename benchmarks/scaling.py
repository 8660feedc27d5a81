"""Scaling of the DEM step with the bed's size and the thread count (issue 25), optionally beside
LIGGGHTS 3.8 and LAMMPS on the same beds in the same run.

The bed is throughput.py's (bench_scene: 1.45-1.55 mm spheres, k = 1000 N/m, e = 0.9, mu = 0.4,
dt = 9 us, the 2-arm blade at 100 rpm), the shell's radius grown as sqrt(particles) so that every
size has the same depth, about 23 mm. Each size is settled once for --settle-s with the blade at
rest (throughput.settled_state, cached in .cache/bench/) by a process of its own at the most
threads. Then each (size, threads) runs throughput.measure in a process of its own (one ti.init
each): the first step, timed apart (compile, or loading Taichi's offline cache), a 50-step
warm-up, then --repeats timed runs of --steps, each from the state saved after the warm-up,
with ti.sync before each clock stop, and a profiled run (Simulator.step with timings: each
phase launched apart, so its shares, not its sum, are what it tells). One row each:
particle-steps/s (median [min, max] over the repeats), bytes of Taichi fields per particle and
the share of the step in the neighbour build, the pairs (first pass and reverse gather), the
walls and the integration (with the guards' read-back).

--peers: right after MixerLab at each (size, threads), LIGGGHTS and LAMMPS on as many MPI ranks
(benchmarks/peers/run_liggghts.peer_rate; decks by liggghts_deck.py and lammps_deck.py from the
same cached bed): 51 untimed steps, then --repeats timed runs of --steps in one process; bytes
per particle from their memory report (all ranks, their fixed overhead included); their own
timing sections (LIGGGHTS counts its walls and integration in "Other", LAMMPS in "Modify").

    python benchmarks/scaling.py [--particles 6000 16000 35000 130000 500000] [--threads 1 2]
        [--steps 400] [--repeats 3] [--settle-s 0.4] [--arch cpu] [--peers] [--json OUT]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PEER_WORK = HERE.parent / ".cache" / "peers"
PHASES = ("neighbours", "pairs", "walls", "integrate")
PEERS = {"liggghts": "LIGGGHTS", "lammps": "LAMMPS"}


def child(n: int, threads: int, args, out: Path) -> None:
    """In a process of its own: settle the bed of n (threads 0) or measure it at `threads`, into out (JSON)."""
    import throughput

    scene = throughput.bench_scene(n)
    state = throughput.settled_state(scene, args.settle_s, max(args.threads), args.arch)
    row = {}
    if threads:
        m = throughput.measure(scene, state, threads, args.steps, args.repeats, args.arch)
        row = {"code": "MixerLab", "particles": scene.n, "threads": threads, "compile_s": m["first_call_s"],
               "median": m["median"], "min": m["min"], "max": m["max"], "rates": m["rates"],
               "bytes_per_particle": m["bytes_per_particle"], "split": {k: m["phases"].get(k, 0.0) for k in PHASES},
               "contacts_per_particle": m["contacts_per_particle"], "rebuild_every": m["rebuild_every"]}
    out.write_text(json.dumps(row))


def in_process(n: int, threads: int, args) -> dict:
    """`child` run as `python scaling.py --child N THREADS ...`; its output without Taichi's banner."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "row.json"
        cmd = [sys.executable, __file__, "--child", str(n), str(threads), str(out), "--threads", *map(str, args.threads),
               "--steps", str(args.steps), "--repeats", str(args.repeats), "--settle-s", str(args.settle_s),
               "--arch", args.arch]
        with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) as proc:
            for line in proc.stdout:
                if not line.startswith("[Taichi]"):
                    print("  " + line, end="", flush=True)
        if proc.returncode:
            raise SystemExit(f"{' '.join(cmd)} failed (rc {proc.returncode})")
        return json.loads(out.read_text())


def peer_row(code: str, n: int, ranks: int, args) -> dict:
    """LIGGGHTS or LAMMPS on the cached bed of n particles at `ranks` MPI ranks."""
    import compare
    import run_liggghts

    work = PEER_WORK / code / f"n{n}" / f"np{ranks}"
    timeout = 900.0 + 5e-6 * n * (compare.WARMUP + args.repeats * args.steps)  # [s] 0.2 M particle-steps/s
    r = run_liggghts.peer_rate(ranks, args.steps, work, args.repeats, compare.WARMUP, timeout=timeout, code=code,
                               particles=n, settle_s=args.settle_s)
    total = sum(r["sections"].values()) or 1.0
    return {"code": PEERS[code], "particles": r["atoms_start"], "threads": ranks, "compile_s": None,
            "median": r["rate"], "min": r["min"], "max": r["max"], "rates": r["rates"],
            "bytes_per_particle": r["bytes_per_particle"], "split": {k: v / total for k, v in r["sections"].items()},
            "sanity": run_liggghts.sanity(r), "command": r["command"]}


HEADER = (f"{'code':<9} {'particles':>9} {'threads':>7} {'compile s':>9} {'M p-steps/s':>11} {'[min, max]':>13} "
          f"{'B/particle':>10} {'load':>5}  time split")


def line(row: dict) -> str:
    compile_s = "-" if row["compile_s"] is None else f"{row['compile_s']:.2f}"
    split = ", ".join(f"{k} {100 * v:.0f}%" for k, v in row["split"].items())
    return (f"{row['code']:<9} {row['particles']:>9} {row['threads']:>7} {compile_s:>9} {row['median'] / 1e6:>11.2f} "
            f"[{row['min'] / 1e6:>5.2f}, {row['max'] / 1e6:>5.2f}] {row['bytes_per_particle']:>10.0f} "
            f"{row['load']:>5.1f}  {split}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--particles", type=int, nargs="+", default=[6000, 16000, 35000, 130000, 500000])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="MixerLab threads = peers' MPI ranks")
    ap.add_argument("--steps", type=int, default=400, help="steps per timed repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--settle-s", type=float, default=0.4, help="settling time of each bed [s] (its cache key)")
    ap.add_argument("--arch", default="cpu", help="MixerLab's numerics.arch (cpu, cuda, ...)")
    ap.add_argument("--peers", action="store_true", help="also LIGGGHTS and LAMMPS, interleaved with MixerLab")
    ap.add_argument("--json", type=Path, help="write the rows here")
    ap.add_argument("--child", nargs=3, metavar=("N", "THREADS", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(int(args.child[0]), int(args.child[1]), args, Path(args.child[2]))
        return
    codes = ["mixerlab"] + (list(PEERS) if args.peers else [])
    versions = ""
    if args.peers:
        sys.path.insert(0, str(HERE / "peers"))
        import run_liggghts

        versions = "".join(f"; {PEERS[code]}: {run_liggghts.version(code)}" for code in PEERS)
    import taichi

    print(f"MixerLab: taichi {'.'.join(map(str, taichi.__version__))}, arch {args.arch}, float32{versions}")
    print(f"{args.repeats} x {args.steps} timed steps; nproc {os.cpu_count()}, {time.strftime('%Y-%m-%d %H:%M %Z')}, "
          f"load average at start {os.getloadavg()[0]:.1f}\n")
    print(HEADER)
    rows = []
    for n in args.particles:
        in_process(n, 0, args)  # settles the bed once (cached), at the most threads
        for threads in args.threads:
            for code in codes:
                row = in_process(n, threads, args) if code == "mixerlab" else peer_row(code, n, threads, args)
                row["load"] = os.getloadavg()[0]
                rows.append(row)
                print(line(row), flush=True)
    print("\n" + HEADER + "\n" + "-" * len(HEADER))
    for row in rows:
        print(line(row))
    if args.peers:
        print("\nMixerLab / the faster peer, same size and threads:")
        for row in rows:
            if row["code"] == "MixerLab":
                best = max(r["median"] for r in rows if r["code"] != "MixerLab" and
                           (r["particles"], r["threads"]) == (row["particles"], row["threads"]))
                print(f"  {row['particles']:>9} particles, {row['threads']} thread(s): {row['median'] / best:.2f}")
        for row in rows:
            if row["code"] != "MixerLab":
                print(f"{row['code']} {row['particles']} particles, {row['threads']} rank(s): {row['sanity']}")
    if args.json:
        args.json.write_text(json.dumps({"argv": sys.argv[1:], "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
