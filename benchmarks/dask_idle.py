"""CPU that a sweep's local Dask cluster burns while its jobs run, with Dask's defaults and with
mixerlab.studies.sweep.QUIET.

A sweep job's task waits on its `mixerlab run` process, so the cluster itself should cost nothing.
This starts the sweep's local cluster (`sweep._client`, one worker), gives the worker a task that
sleeps as a job's task waits, and reads the CPU time [s] of the driver (scheduler and client) and of
each worker process from /proc over a window, after a warm-up. Linux only.

    python benchmarks/dask_idle.py [--window-s 20] [--repeats 2]
"""

import argparse
import os
import subprocess
import time

from mixerlab.studies.sweep import QUIET, _client

TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU time [s] of a process."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def descendants(pid: int) -> list[int]:
    """Every process below pid."""
    kids = [int(p) for p in subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()]
    return kids + [d for k in kids for d in descendants(k)]


def idle_share(quiet: bool, window_s: float) -> tuple[float, float]:
    """(driver, workers) CPU over the window, in % of one core, while the one worker's task sleeps."""
    with _client(None, 1, quiet=quiet) as client:
        task = client.submit(time.sleep, window_s + 10, pure=False)
        time.sleep(5)  # warm-up: the worker has started and taken the task
        me, kids = os.getpid(), descendants(os.getpid())
        before = {p: cpu_s(p) for p in [me, *kids]}
        start = time.perf_counter()
        time.sleep(window_s)
        wall = time.perf_counter() - start
        used = {p: cpu_s(p) - before[p] for p in before}
        task.cancel()
    return 100 * used[me] / wall, 100 * sum(used[p] for p in kids) / wall


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--window-s", type=float, default=20.0)
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args()
    print(f"QUIET = {QUIET}")
    print("| cluster | driver, % of a core | worker processes, % of a core |")
    print("|---|---|---|")
    for _ in range(args.repeats):
        for quiet in (False, True):
            driver, workers = idle_share(quiet, args.window_s)
            print(f"| {'QUIET' if quiet else 'Dask defaults'} | {driver:.1f} | {workers:.1f} |", flush=True)


if __name__ == "__main__":
    main()
