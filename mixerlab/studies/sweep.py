"""`mixerlab sweep SWEEP.toml [--scheduler ADDRESS] [--workers N] [--out DIR]`: sweeps and seed ensembles
of ordinary runs on Dask, with error bars.

A sweep file (presets/sweeps/*.toml; a shipped one may be named without its folder and suffix):

    base = "smoke"              # the preset, a .toml path or a shipped preset's name (as `mixerlab run` takes it)
    seeds = 2                   # each point runs with seed = 1 .. seeds (the seed of the fill); default 1
    combine = "cross"           # "cross": every combination of the axes' values; "zip": their i-th values together
    reference = {"numerics.dt_fraction" = 0.025}  # optional: the point the others are compared with

    [set]                       # optional: `--set` overrides for every job
    "protocol.run_s" = 0.2

    [axes]                      # optional: `--set` key -> its values (none: one point, an ensemble of seeds)
    "numerics.dt_fraction" = [0.05, 0.025]

`seed`, `numerics.threads` and `output.path` are set by the sweep itself. Every job's config is checked
before anything starts.

Each job (a point and a seed) is one `mixerlab run` in a fresh process, started by a task on a Dask
worker, with numerics.threads = 1 and no bed cache (each job settles its own bed, so wall times
compare), into DIR/runs/NAME.h5 (NAME from the axis values and the seed). The task then measures the
run with report.analyze_run (the measures of `mixerlab analyze`) and writes its record atomically to
DIR/runs/NAME.json. A job with a record there (and a complete run, unless a guard stopped it) is not
run again, except a guard stop when the sweep's guards have changed since (e.g. `[set]
"guards.max_overlap_fraction" = 0.2`): the guards do not shape the trajectory, so it goes on from
its checkpoint, and the finished jobs stay as they are. An unfinished one (a killed sweep, a machine restart) continues from its checkpoint with
`mixerlab run --resume`, else (no checkpoint, or one `--resume` refuses) starts again with --overwrite;
resumed_from_step says where it went on from. wall_s is the job's wall time: its last `mixerlab run`
process's whole life (start-up and kernel compilation included) and, for a job that went on from a
checkpoint, the stepping time its run file records up to that checkpoint (`job_wall_s`; the earlier
processes' start-ups and any steps after their last checkpoint are not counted). particle_steps_per_s
is the job's particles x steps over wall_s. With --scheduler, DIR and the preset must be at the same
paths on the workers' machines.

DIR/results.csv and .json: one row per job (settings, outcome, wall_s, particle_steps_per_s, the
flattened summary). DIR/points.csv and .json: one row per point and measure over the seeds that ran to
the end (guard stops are counted, never averaged): n, mean, sd and the 95 % Student t interval; and,
with a reference, the difference from the reference's mean with its 95 % Welch interval, which counts
only when it excludes 0.
"""
from __future__ import annotations

import argparse
import csv
import ctypes
import importlib.util
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from mixerlab.io.atomic import atomic_path
from mixerlab.settings.errors import UsageError
from mixerlab.analysis.stats import mean_interval, welch_difference
from mixerlab.io.sweep_file import FINISHED, GUARD_STOP, Job, Sweep, flatten, load_sweep, plan, points

try:
    _PRCTL = ctypes.CDLL(None, use_errno=True).prctl  # Linux
except (OSError, AttributeError):
    _PRCTL = None
PR_SET_PDEATHSIG = 1


def _result_path(job: Job) -> Path:
    return Path(job.run).with_suffix(".json")


def finished(job: Job) -> dict | None:
    """The job's record if it finished in an earlier sweep (record there, run complete or guard-stopped).
    A record made under other guards only (the same trajectory fingerprint) still counts, except a guard
    stop's: that job goes on from its checkpoint under this sweep's guards (a wider one, say)."""
    from mixerlab.runner.status import run_is_complete

    path = _result_path(job)
    if not path.is_file():
        return None
    record = json.loads(path.read_text())
    if record.get("digest") != job.digest:
        if _fingerprint(record, job) != job.fingerprint:
            raise UsageError(f"'{path}' was made with other settings than this sweep's job (another base or [set]); "
                             f"give another --out, or remove it to run the job again")
        if record["outcome"] == GUARD_STOP:
            return None
    if record["outcome"] == "ok" and not run_is_complete(Path(job.run)):
        return None
    return record


def _fingerprint(record: dict, job: Job) -> str | None:
    """The trajectory fingerprint of the record's run: the record's own, else (a record from before
    2026-12-25) its run file's, else None."""
    from mixerlab.io.runfile import run_provenance

    if "fingerprint" in record:
        return record["fingerprint"]
    try:
        return run_provenance(job.run).get("config_fingerprint")
    except (OSError, RuntimeError, ValueError, KeyError):
        return None


def _outcome(done: subprocess.CompletedProcess) -> tuple[str, str]:
    """("ok", ""), ("guard stop", the diagnosis) or ("failed", why) from `mixerlab run`'s exit code and stderr."""
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    said = [line.removeprefix("mixerlab run: ") for line in lines if line.startswith("mixerlab run: ")]
    message = said[-1] if said else (lines[-1] if lines else "")
    if done.returncode == 0:
        return "ok", ""
    if done.returncode == 1 and message.startswith("simulation failed: "):
        return GUARD_STOP, message.removeprefix("simulation failed: ")
    return "failed", f"mixerlab run exited {done.returncode}: {message}"


def _plain(value):
    """JSON-safe: NaN and infinities become null."""
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _write_json(path: Path, data) -> None:
    """Write JSON atomically (io.atomic.atomic_path)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1))


def _stop_with_worker() -> None:
    """In a job's `mixerlab run` before it starts (Linux): SIGTERM it (a checkpoint, exit 143) when the
    worker that started it dies, so that no run goes on writing into DIR after the sweep was killed."""
    _PRCTL(PR_SET_PDEATHSIG, signal.SIGTERM)


def _checkpoint_step(run: Path) -> int | None:
    """The step of run's checkpoint RUN.ckpt.h5 when the run file and a readable checkpoint both exist."""
    from mixerlab.io.checkpoint import load_checkpoint

    if not run.is_file():
        return None
    try:
        return int(load_checkpoint(run.with_suffix(".ckpt.h5"), arrays=False)[1]["state"]["steps"])
    except (OSError, ValueError, KeyError):
        return None


def job_wall_s(frames, resumed_from: int, process_s: float) -> float:
    """A job's wall time [s]: process_s, its last process's, and the stepping time that the run file
    (frames, io.read_run's) records at its frame of step resumed_from, the checkpoint that process
    went on from (0 when it started afresh, or for a run file without a wall_s series)."""
    from mixerlab.runner.status import WALL

    wall = frames.observables.get(WALL)
    kept = [k for k, step in enumerate(frames.steps) if step <= resumed_from] if resumed_from > 0 else []
    before = float(wall[kept[-1]]) if wall is not None and kept and math.isfinite(wall[kept[-1]]) else 0.0
    return before + process_s


def run_job(job: Job) -> dict:
    """Run one job (on a Dask worker): `mixerlab run` in a fresh process (continuing an unfinished run
    from its checkpoint), then report.analyze_run. Writes the record beside the run file when the job
    finished (ok or guard stop); returns it."""
    from mixerlab.io import read_run
    from mixerlab.report.measures import analyze_run

    run = Path(job.run)
    run.parent.mkdir(parents=True, exist_ok=True)

    def mixerlab_run(mode: str) -> subprocess.CompletedProcess:
        argv = [sys.executable, "-m", "mixerlab.cli", "run", job.base, "--out", str(run), mode, "--quiet",
                "--no-bed-cache", *(a for item in job.overrides for a in ("--set", item))]
        return subprocess.run(argv, capture_output=True, text=True, preexec_fn=_stop_with_worker if _PRCTL else None)

    start = time.perf_counter()
    resumed_from = _checkpoint_step(run)
    done = mixerlab_run("--resume") if resumed_from is not None else None
    if done is None or done.returncode == 2:  # nothing to resume, or a checkpoint --resume refuses
        resumed_from, start = 0, time.perf_counter()
        done = mixerlab_run("--overwrite")
    wall = time.perf_counter() - start
    outcome, diagnosis = _outcome(done)
    record = {**job.settings(), "outcome": outcome, "diagnosis": diagnosis, "wall_s": wall,
              "resumed_from_step": resumed_from}
    try:
        if outcome in FINISHED:
            frames = read_run(run)
            steps = int(frames.steps[-1])
            wall = job_wall_s(frames, resumed_from, wall)
            record |= {"wall_s": wall, "particles": frames.n_particles, "steps": steps,
                       "particle_steps_per_s": frames.n_particles * steps / wall}
        if outcome == "ok":
            measures = flatten(analyze_run(run).summary())
            record |= {k: v for k, v in measures.items() if k not in record}
    except (OSError, KeyError, ValueError) as exc:
        record |= {"outcome": "failed", "diagnosis": f"cannot measure {run.name}: {exc}"}
    record |= {"run": f"runs/{run.name}", "digest": job.digest, "fingerprint": job.fingerprint}
    record = {k: _plain(v) for k, v in record.items()}
    if record["outcome"] in FINISHED:
        _write_json(_result_path(job), record)
    return record


# ----- many jobs on Dask -------------------------------------------------------------------------


# A job's task only waits on its `mixerlab run` process, so Dask's samplers of its own threads (the
# profiler every 10 ms, the event loop's tick every 20 ms, the memory and system monitors) are all
# that a local cluster does: about 10 % of a core, idle (benchmarks/dask_idle.py).
QUIET = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
         "distributed.worker.memory.monitor-interval": "1s", "distributed.admin.system-monitor.interval": "1s"}


@contextmanager
def _client(scheduler: str | None, workers: int, quiet: bool = True) -> Iterator:
    """A Dask client of the cluster at scheduler, else of a local cluster of worker processes (with
    Dask's own samplers slowed or off, QUIET, unless not quiet)."""
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler is None:
        with dask.config.set(QUIET if quiet else {}), \
                LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                             dashboard_address="127.0.0.1:8787") as cluster, Client(cluster) as client:
            yield client
        return
    try:
        client = Client(scheduler, timeout="10s")
    except (OSError, ValueError, TimeoutError) as exc:
        raise UsageError(f"--scheduler: cannot reach the Dask scheduler '{scheduler}': {exc}") from None
    with client:
        yield client


def dashboard(client) -> str:
    """The address of the cluster's Dask dashboard (its plots need bokeh, which the link's page asks for)."""
    link = client.dashboard_link
    return link if importlib.util.find_spec("bokeh") else f"{link} (its plots need bokeh: pip install bokeh)"


def execute(client, jobs: list[Job]) -> list[dict]:
    """Run the jobs on the client's cluster, with a progress bar; their records, in the jobs' order."""
    from dask.distributed import as_completed
    from tqdm import tqdm

    futures = {client.submit(run_job, job, pure=False): i for i, job in enumerate(jobs)}
    records = [{}] * len(jobs)
    for future in tqdm(as_completed(futures), total=len(futures), unit="job", desc="sweep", file=sys.stderr,
                       dynamic_ncols=True):
        i = futures[future]
        try:
            records[i] = future.result()
        except Exception as exc:  # the task could not run (a worker died, or the job cannot be unpickled there)
            records[i] = {**jobs[i].settings(), "outcome": "failed", "diagnosis": f"{type(exc).__name__}: {exc}"}
    return records


def check_cluster(scheduler: str | None, workers: int | None) -> None:
    """--scheduler and --workers: one or the other, and at least one worker."""
    if scheduler and workers is not None:
        raise UsageError("--workers sizes the local cluster; with --scheduler the cluster's own workers run the jobs")
    if workers is not None and workers < 1:
        raise UsageError(f"--workers {workers}: must be at least 1")


def run_plans(plans: list[list[Job]], scheduler: str | None, workers: int | None) -> tuple[list[list[dict]], int]:
    """The records of several planned sweeps, each in its jobs' order, and how many jobs ran now: the
    unfinished jobs of all of them run together on one Dask cluster, finished ones are read back."""
    done = [[finished(job) for job in jobs] for jobs in plans]
    todo = [job for jobs, records in zip(plans, done) for job, record in zip(jobs, records) if record is None]
    if todo:
        with _client(scheduler, min(workers or os.cpu_count() or 1, len(todo))) as client:
            print(f"mixerlab sweep: Dask dashboard: {dashboard(client)}", file=sys.stderr)
            fresh = iter(execute(client, todo))
        done = [[record or next(fresh) for record in records] for records in done]
    return done, len(todo)


# ----- the tables ------------------------------------------------------------------------------


def _numbers(records: list[dict], measure: str) -> list[float]:
    values = [r.get(measure) for r in records]
    return [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]


def _measures(records: list[dict], settings: list[str]) -> list[str]:
    """The numeric columns of the records, in order of appearance, other than the settings."""
    names = dict.fromkeys(["wall_s", "particle_steps_per_s"])
    for record in records:
        names.update(dict.fromkeys(k for k, v in record.items()
                                   if isinstance(v, (int, float)) and not isinstance(v, bool)))
    return [name for name in names if name not in settings]


def point_rows(sweep: Sweep, records: list[dict]) -> list[dict]:
    """Per point and measure, over the seeds that ran to the end: n, mean, sd, 95 % t interval; with a
    reference, the difference from its mean, the 95 % Welch interval and whether it counts."""
    keys = list(sweep.axes)
    at = {}
    for record in records:
        at.setdefault(tuple(record[k] for k in keys), []).append(record)
    ok = {p: [r for r in rs if r["outcome"] == "ok"] for p, rs in at.items()}
    reference = ok.get(tuple(sweep.reference[k] for k in keys), []) if sweep.reference else None
    measures = _measures([r for rs in ok.values() for r in rs], [*keys, "seed", "resumed_from_step"])
    rows = []
    for point in points(sweep):
        here = tuple(point.values())
        count = {o: sum(r["outcome"] == o for r in at.get(here, [])) for o in (GUARD_STOP, "failed")}
        for measure in measures:
            values = _numbers(ok.get(here, []), measure)
            s = mean_interval(values)
            row = {**point, "measure": measure, "n": s.n, "guard_stops": count[GUARD_STOP], "failed": count["failed"],
                   "mean": s.mean, "sd": s.sd, "ci95_low": s.low, "ci95_high": s.high,
                   "reference": point == sweep.reference}
            if reference is not None and point != sweep.reference:
                d = welch_difference(values, _numbers(reference, measure))
                row |= {"diff": d.diff, "diff_ci95_low": d.low, "diff_ci95_high": d.high, "counts": d.counts}
            rows.append({k: _plain(v) for k, v in row.items()})
    return rows


def write_tables(sweep: Sweep, out: Path, records: list[dict]) -> list[dict]:
    """DIR/results.csv and .json (the records) and DIR/points.csv and .json; returns the point rows."""
    out.mkdir(parents=True, exist_ok=True)
    write_table(out / "results", records)
    rows = point_rows(sweep, records)
    write_table(out / "points", rows)
    return rows


def write_table(stem: Path, rows: list[dict]) -> None:
    """stem.csv (columns in order of appearance, blank where a row has none) and stem.json."""
    columns = list(dict.fromkeys(k for row in rows for k in row))
    with stem.with_suffix(".csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, columns, restval="")
        writer.writeheader()
        writer.writerows(rows)
    stem.with_suffix(".json").write_text(json.dumps(rows, indent=1))


# ----- the command -------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sweep", help="sweep file (TOML: base, seeds, combine, [set], [axes], reference; e.g. "
                   "presets/sweeps/smoke-dt.toml), or a shipped sweep's name (smoke-dt)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://host:8786 "
                   "(default: a local cluster of --workers processes)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="worker processes of the local cluster (default: one a core)")
    p.add_argument("--out", type=Path, metavar="DIR", help="sweep folder (default: sweeps/<sweep file name>)")


def command(args: argparse.Namespace) -> int:
    """`mixerlab sweep`: check everything, run the unfinished jobs on Dask, write the tables."""
    check_cluster(args.scheduler, args.workers)
    sweep = load_sweep(args.sweep)
    out = (args.out or Path("sweeps") / sweep.path.stem).resolve()
    jobs = plan(sweep, out)
    (records,), ran = run_plans([jobs], args.scheduler, args.workers)
    write_tables(sweep, out, records)
    tally = {o: sum(r["outcome"] == o for r in records) for o in ("ok", GUARD_STOP, "failed")}
    print(f"{len(jobs)} jobs ({ran} run now, {len(jobs) - ran} finished before): {tally['ok']} ok, "
          f"{tally[GUARD_STOP]} guard stops, {tally['failed']} failed; wrote {out}/results.csv, results.json, "
          f"points.csv and points.json")
    for record in records:
        if record["outcome"] == "failed":
            print(f"mixerlab sweep: {record['job']}: {record['diagnosis']}", file=sys.stderr)
    return 1 if tally["failed"] else 0
