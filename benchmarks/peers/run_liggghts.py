"""Run the LIGGGHTS twin of the throughput scene (liggghts_deck.py), or the LAMMPS one (lammps_deck.py),
and measure particle-steps/s.

One LIGGGHTS (or LAMMPS) process per rank count: `run WARMUP` (untimed: setup, first neighbour builds), then
REPEATS timed `run STEPS`. Each timed run's "Loop time of X on P procs for N steps with M atoms"
gives one rate M*N/X; LIGGGHTS's loop time excludes the run setup. The per-section breakdown
(Pair/Neigh/Comm/Outpt/Modfy/Other), the memory per rank and the thermo columns (atoms, mean speed, mean azimuthal
speed, furthest radius and height) of the last timed run are kept for the sanity check.

    python benchmarks/peers/run_liggghts.py [--code liggghts|lammps] [--ranks 1 2] [--steps 2000] [--repeats 3] [--warmup 200]
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import lammps_deck  # noqa: E402
import liggghts_deck  # noqa: E402

PEERS = {"liggghts": ("liggghts", liggghts_deck), "lammps": ("lmp", lammps_deck)}  # code: (binary, deck writer)
LOOP = re.compile(r"Loop time of ([\d.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")
# LIGGGHTS 3.8 prints "Pair  time (%) = 2.4664 (69.3552)"; newer LAMMPS prints "Pair | min | avg | max | %varavg | %total"
SECTION_OLD = re.compile(r"^(\w+)\s+time \(%\) = ([\d.eE+-]+) \(([\d.eE+-]+)\)", re.M)
SECTION_NEW = re.compile(r"^(\w+)\s*\|\s*[\d.eE+-]+\s*\|\s*([\d.eE+-]+)\s*\|\s*[\d.eE+-]+\s*\|\s*[\d.eE+-]+\s*\|\s*([\d.eE+-]+)", re.M)
# LIGGGHTS: "Memory usage per processor = 25.1 Mbytes";
# LAMMPS: "Per MPI rank memory allocation (min/avg/max) = 11.9 | 11.9 | 11.9 Mbytes"
MEMORY = re.compile(r"(?:Memory usage per processor = |memory allocation \(min/avg/max\) = [\d.eE+-]+ \| )([\d.eE+-]+)")


def binary(code: str = "liggghts") -> str:
    path = shutil.which(PEERS[code][0])
    if path is None:
        raise SystemExit(f"{PEERS[code][0]} not found: apt-get install -y liggghts lammps openmpi-bin")
    return path


def version(code: str = "liggghts") -> str:
    """The first line the binary prints for -h."""
    out = subprocess.run([binary(code), "-h"], capture_output=True, text=True, input="").stdout
    return next(line for line in out.splitlines() if line.strip())


def command(ranks: int, deck: str = "in.mixer", code: str = "liggghts") -> list[str]:
    """The command line: the plain binary for 1 rank, mpirun for more."""
    base = [binary(code), "-in", deck, "-log", "none", "-nocite"]
    if ranks == 1:
        return base
    # the 2 cores are shared with other work: unpinned ranks that yield while they wait for a message
    # (OpenMPI busy-polls by default, which halves LIGGGHTS's 2-rank rate when the machine is loaded)
    return ["mpirun", "--allow-run-as-root", "--oversubscribe", "--bind-to", "none",
            "--mca", "mpi_yield_when_idle", "1", "-np", str(ranks)] + base


def parse(text: str) -> list[dict]:
    """One dict per run in the output: loop time, procs, steps, atoms, rate, sections, thermo, memory
    per rank [MB] (LAMMPS: the average)."""
    runs = []
    for block in re.split(r"(?=^Setting up (?:Verlet )?run)", text, flags=re.M):
        m = LOOP.search(block)
        if not m:
            continue
        seconds, procs, steps, atoms = float(m.group(1)), int(m.group(2)), int(m.group(3)), int(m.group(4))
        tail = block[m.end():]
        sections = {name: float(t) for name, t, _ in SECTION_OLD.findall(tail)}
        if not sections:
            sections = {name: float(t) for name, t, _ in SECTION_NEW.findall(tail)}
        thermo = _thermo(block[:m.start()])
        memory = MEMORY.search(block)
        runs.append({"loop_s": seconds, "procs": procs, "steps": steps, "atoms": atoms,
                     "rate": atoms * steps / seconds if seconds > 0 else float("nan"), "sections": sections,
                     "thermo": thermo, "memory_mb": float(memory.group(1)) if memory else float("nan")})
    return runs


def _thermo(block: str) -> list[dict]:
    """Thermo rows (header 'Step Atoms ...') of one run as dicts."""
    lines = block.splitlines()
    for k, line in enumerate(lines):
        if line.split()[:2] == ["Step", "Atoms"]:
            names = line.split()
            rows = []
            for row in lines[k + 1:]:
                parts = row.split()
                if len(parts) != len(names):
                    break
                try:
                    rows.append(dict(zip(names, map(float, parts))))
                except ValueError:
                    break
            return rows
    return []


def peer_rate(ranks: int, steps: int, workdir, repeats: int = 1, warmup: int = 200, mesh_edge: float = 0.0,
              timeout: float = 900.0, code: str = "liggghts", particles: int = liggghts_deck.PARTICLES,
              settle_s: float = liggghts_deck.SETTLE_S) -> dict:
    """Particle-steps/s of LIGGGHTS (code "lammps": LAMMPS) on `ranks` MPI ranks, on the settled bed of
    `particles` (throughput.settled_state): `warmup` untimed steps, then `repeats` timed runs of
    `steps`. Returns rate (median), rates, min, max, atoms (at the end), the section breakdown,
    thermo and memory of the last timed run, bytes_per_particle (memory of all ranks over atoms),
    the wall time of the whole process and the output. mesh_edge: LIGGGHTS's blade mesh only."""
    workdir = Path(workdir)
    extra = {"mesh_edge": mesh_edge} if code == "liggghts" else {}
    info = PEERS[code][1].prepare(workdir, steps=steps, warmup=warmup, repeats=repeats, processors="* * 1",
                                  particles=particles, settle_s=settle_s, **extra)
    cmd = command(ranks, code=code)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True, timeout=timeout, env=env)
    wall = time.perf_counter() - start
    out = proc.stdout + proc.stderr
    (workdir / f"out.{ranks}ranks.txt").write_text(out)
    runs = parse(out)
    if proc.returncode != 0 or len(runs) != repeats + 1:
        err = "\n".join(line for line in out.splitlines() if "ERROR" in line) or out[-2000:]
        raise RuntimeError(f"{' '.join(cmd)} in {workdir} failed (rc {proc.returncode}, {len(runs)} runs parsed): {err}")
    timed = runs[1:]
    rates = [r["rate"] for r in timed]
    last = timed[-1]
    return {"ranks": ranks, "procs": last["procs"], "steps": steps, "repeats": repeats, "atoms": last["atoms"],
            "atoms_start": info["atoms"], "rate": statistics.median(rates), "rates": rates,
            "min": min(rates), "max": max(rates), "sections": last["sections"], "thermo": last["thermo"],
            "bytes_per_particle": last["memory_mb"] * 2**20 * last["procs"] / last["atoms"], "wall_s": wall,
            "command": " ".join(cmd), "triangles": info["triangles"], "output": out}


def sanity(r: dict) -> str:
    """One line: atoms kept, and the last thermo row (mean speed, azimuthal speed, r_max, z_max)."""
    row = r["thermo"][-1] if r["thermo"] else {}
    t = {k[2:] if k.startswith("c_") else k: v for k, v in row.items()}  # LIGGGHTS heads c_vmean as vmean
    kept = "all atoms kept" if r["atoms"] == r["atoms_start"] else f"LOST {r['atoms_start'] - r['atoms']} atoms"
    return (f"{kept} ({r['atoms']}); step {t.get('Step', float('nan')):.0f}: mean |v| {t.get('vmean', float('nan')):.4f} m/s, "
            f"mean v_theta {t.get('vtheta', float('nan')):+.4f} m/s, r_max {1e3 * t.get('rmax', float('nan')):.2f} mm, "
            f"z_max {1e3 * t.get('zmax', float('nan')):.2f} mm")


def sections_line(r: dict) -> str:
    total = sum(r["sections"].values()) or 1.0
    return ", ".join(f"{k} {100 * v / total:.0f}%" for k, v in sorted(r["sections"].items(), key=lambda kv: -kv[1]))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--code", choices=sorted(PEERS), default="liggghts")
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--steps", type=int, default=2000, help="steps per timed run")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per rank count")
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--mesh-edge", type=float, default=0.0, help="subdivide the blade mesh to edges <= this [m]")
    ap.add_argument("--workdir", default=None, help="default .cache/peers/CODE")
    args = ap.parse_args(argv)
    workdir = args.workdir or PEERS[args.code][1].DEFAULT_WORKDIR
    print(f"{version(args.code)}\nnproc {os.cpu_count()}, {args.repeats} x {args.steps} timed steps after {args.warmup} warm-up, "
          f"{time.strftime('%Y-%m-%d %H:%M %Z')}, load average {os.getloadavg()[0]:.1f}\n")
    header = f"{'ranks':>5} {'M p-steps/s':>11} {'spread':>13} {'wall s':>7}  sections (share of loop time)"
    print(header)
    print("-" * len(header))
    results = []
    for ranks in args.ranks:
        r = peer_rate(ranks, args.steps, Path(workdir) / f"np{ranks}", args.repeats, args.warmup, args.mesh_edge,
                      code=args.code)
        results.append(r)
        print(f"{ranks:>5} {r['rate'] / 1e6:>11.2f} {r['min'] / 1e6:>6.2f}-{r['max'] / 1e6:<6.2f} {r['wall_s']:>7.1f}  "
              f"{sections_line(r)}", flush=True)
    print()
    for r in results:
        print(f"{r['ranks']} rank(s): {sanity(r)}")
    blade = f"{results[0]['triangles']} triangles" if results[0]["triangles"] else "block regions"
    print(f"\ncommand: {results[0]['command']} (in the work directory; blade {blade})")


if __name__ == "__main__":
    main()
