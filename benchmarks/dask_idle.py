"""CPU that a sweep's local Dask cluster burns while its jobs run, with Dask's defaults and with
mixerlab.studies.sweep.QUIET.

A sweep job's task waits on its `mixerlab run` process, so the cluster itself should cost nothing.
This starts the sweep's local cluster (`sweep._client`, one worker), gives the worker a task that
sleeps as a job's task waits, and reads the CPU time [s] of the driver (scheduler and client) and of
each worker process (psutil, which Dask's distributed needs) over a window, after a warm-up.

    python benchmarks/dask_idle.py [--window-s 20] [--repeats 2]
"""

import argparse
import time

import psutil

from mixerlab.studies.sweep import QUIET, _client


def cpu_s(process: psutil.Process) -> float:
    """User + system CPU time [s] of a process."""
    times = process.cpu_times()
    return times.user + times.system


def idle_share(quiet: bool, window_s: float) -> tuple[float, float]:
    """(driver, workers) CPU over the window, in % of one core, while the one worker's task sleeps."""
    with _client(None, 1, quiet=quiet) as client:
        task = client.submit(time.sleep, window_s + 10, pure=False)
        time.sleep(5)  # warm-up: the worker has started and taken the task
        me = psutil.Process()
        kids = me.children(recursive=True)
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
