"""mixerlab sweep: a shipped sweep on a local Dask cluster, its resumption, a separate scheduler and
worker, bad sweep files, and the statistics (t interval, Welch difference, guard stops left out)."""
import contextlib
import csv
import io
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import mixerlab.studies.sweep
from mixerlab.cli import main
from mixerlab.io import read_run
from mixerlab.io.checkpoint import load_checkpoint
from mixerlab.runner.status import run_is_complete
from mixerlab.analysis.stats import mean_interval, t_quantile, welch_difference
from mixerlab.report.measures import analyze_run
from mixerlab.studies.sweep import Sweep, job_wall_s, point_rows

MIXED = "percent_mixed_at_13_rev.quadrants"
DASK = Path(sys.executable).parent / "dask"
ROOT = Path(__file__).resolve().parent.parent


def sweep(*argv) -> int:
    """`mixerlab sweep ARGV` through mixerlab.cli."""
    return main(["sweep", *map(str, argv)])


def _no_cluster(*_):
    raise AssertionError("a Dask cluster was started")


@pytest.fixture(scope="module")
def smoke_dt(tmp_path_factory):
    """The shipped smoke-dt sweep (2 points x 2 seeds) on a local cluster of 2 workers; (DIR, stdout)."""
    out = tmp_path_factory.mktemp("sweep") / "smoke-dt"
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = sweep("smoke-dt", "--workers", "2", "--out", out)
    assert code == 0, stderr.getvalue()[-2000:]
    assert "Dask dashboard: http://" in stderr.getvalue()
    return out, stdout.getvalue()


@pytest.mark.slow
def test_shipped_sweep_runs_on_a_local_cluster_into_tables(smoke_dt):
    out, stdout = smoke_dt
    assert "4 jobs (4 run now, 0 finished before): 4 ok, 0 guard stops, 0 failed" in stdout
    results = json.loads((out / "results.json").read_text())
    assert [(r["numerics.dt_fraction"], r["seed"]) for r in results] == [(0.1, 1), (0.1, 2), (0.05, 1), (0.05, 2)]
    for r in results:
        assert (out / r["run"]).is_file() and (out / r["run"]).with_suffix(".json").is_file()
        assert r["outcome"] == "ok" and r["wall_s"] > 0 and r["particle_steps_per_s"] > 0
    # a job's measures are those `mixerlab analyze` reads from its run file, exactly
    summary = analyze_run(out / results[0]["run"]).summary()
    assert results[0][MIXED] == summary["percent_mixed_at_13_rev"]["quadrants"]
    assert results[0]["omega_core_rad_s"] == summary["omega_core_rad_s"]
    assert len(list(csv.DictReader((out / "results.csv").open()))) == 4
    points = {(p["numerics.dt_fraction"], p["measure"]): p for p in json.loads((out / "points.json").read_text())}
    steps_ref, steps = points[(0.05, "steps")], points[(0.1, "steps")]
    assert steps_ref["reference"] and "diff" not in steps_ref and steps_ref["n"] == 2
    assert steps["diff"] == pytest.approx(-steps_ref["mean"] / 2, rel=0.01) and steps["counts"]  # half the steps
    # a point's row is the interval of its own seeds, and its difference is from the reference's seeds
    values = {dt: [r[MIXED] for r in results if r["numerics.dt_fraction"] == dt] for dt in (0.1, 0.05)}
    s, d = mean_interval(values[0.1]), welch_difference(values[0.1], values[0.05])
    mixed = points[(0.1, MIXED)]
    assert (mixed["n"], mixed["mean"], mixed["ci95_low"], mixed["ci95_high"]) == (2, s.mean, s.low, s.high)
    assert (mixed["diff"], mixed["diff_ci95_low"], mixed["diff_ci95_high"]) == (d.diff, d.low, d.high)
    assert mixed["counts"] == d.counts


@pytest.mark.slow
def test_second_sweep_reruns_nothing(smoke_dt, monkeypatch, capsys, tmp_path):
    out, _ = smoke_dt
    runs = sorted((out / "runs").iterdir())
    stamps = [p.stat().st_mtime_ns for p in runs]
    monkeypatch.setattr(mixerlab.studies.sweep, "_client", _no_cluster)
    assert sweep("smoke-dt", "--out", out) == 0
    assert "4 jobs (0 run now, 4 finished before): 4 ok" in capsys.readouterr().out
    assert sorted((out / "runs").iterdir()) == runs and [p.stat().st_mtime_ns for p in runs] == stamps
    other = tmp_path / "other.toml"  # the same jobs' names with other settings: refused, nothing touched
    other.write_text('base = "smoke"\nseeds = 2\n[set]\n"impeller.rpm" = 120.0\n'
                     '[axes]\n"numerics.dt_fraction" = [0.1, 0.05]\n')
    assert sweep(other, "--out", out) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "was made with other settings" in err[0]
    assert [p.stat().st_mtime_ns for p in runs] == stamps


def _alive(group: int) -> list[str]:
    """The processes of a process group that still run (zombies aside)."""
    ps = subprocess.run(["ps", "-o", "pid=,stat=,args=", "-g", str(group)], capture_output=True, text=True).stdout
    return [line for line in ps.splitlines() if line.split()[1][0] != "Z"]


@pytest.mark.slow
def test_a_killed_sweep_keeps_its_finished_jobs_and_leaves_no_run_behind(tmp_path, capsys):
    """`kill PID` of the sweep while its second job runs: the first job's record stays, the running
    `mixerlab run` stops with its worker (a checkpoint), and the next sweep runs only the second job,
    on from its checkpoint."""
    path, out = tmp_path / "ensemble.toml", tmp_path / "out"
    path.write_text('base = "smoke"\nseeds = 2\n[set]\n"protocol.run_s" = 0.05\n')
    code = "import sys; from tests.test_sweep import sweep; sys.exit(sweep(*sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", code, path, "--workers", "1", "--out", out], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while not (out / "runs" / "seed-2.ckpt.h5").exists():  # the first job has finished, the second runs
            assert proc.poll() is None and time.monotonic() < deadline, "the second job did not start"
            time.sleep(0.2)
        proc.terminate()
        proc.wait(timeout=60)
        deadline = time.monotonic() + 30
        while _alive(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _alive(proc.pid)
    finally:
        if _alive(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
    assert [p.name for p in out.glob("runs/*.json")] == ["seed-1.json"]
    assert not run_is_complete(out / "runs" / "seed-2.h5")  # stopped, not left to go on as an orphan
    stopped_at = load_checkpoint(out / "runs" / "seed-2.ckpt.h5", arrays=False)[1]["state"]["steps"]
    assert sweep(path, "--workers", "1", "--out", out) == 0
    assert "2 jobs (1 run now, 1 finished before): 2 ok" in capsys.readouterr().out
    first, second = (json.loads((out / "runs" / f"seed-{i}.json").read_text()) for i in (1, 2))
    assert first["resumed_from_step"] == 0 and 0 < stopped_at == second["resumed_from_step"] < second["steps"]
    assert run_is_complete(out / "runs" / "seed-2.h5")
    # the resumed job's wall time holds both processes' stepping (the run file's), and its start-up
    stepping = read_run(out / "runs" / "seed-2.h5").observables["wall_s"]
    assert second["wall_s"] > stepping[-1] > stepping[0] >= 0
    assert second["particle_steps_per_s"] == pytest.approx(second["particles"] * second["steps"] / second["wall_s"])


def test_a_jobs_wall_time_adds_the_stepping_its_run_file_holds_up_to_the_checkpoint_it_went_on_from():
    frames = SimpleNamespace(steps=np.array([0, 100, 200, 300]), observables={"wall_s": np.array([0.5, 2.0, 3.0, 4.0])})
    assert job_wall_s(frames, 200, 10.0) == 13.0   # went on from step 200, stepped 3 s before
    assert job_wall_s(frames, 250, 10.0) == 13.0   # a checkpoint between frames: the frame before it
    assert job_wall_s(frames, 0, 10.0) == 10.0     # started afresh
    assert job_wall_s(SimpleNamespace(steps=frames.steps, observables={}), 200, 10.0) == 10.0  # no wall_s series


@pytest.fixture
def scheduler(tmp_path):
    """A `dask scheduler` and a `dask worker` on 127.0.0.1 (a free port), each in its own process group,
    stopped at the end whatever happens; yields the scheduler's address."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    log = (tmp_path / "dask.log").open("w")
    procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
                              "--dashboard-address", "127.0.0.1:0"],
                              stdout=log, stderr=log, start_new_session=True)]
    try:
        deadline = time.monotonic() + 60
        while socket.socket().connect_ex(("127.0.0.1", port)) != 0:
            assert time.monotonic() < deadline and procs[0].poll() is None, "the dask scheduler did not start"
            time.sleep(0.2)
        procs.append(subprocess.Popen([DASK, "worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--nworkers",
                                       "1", "--no-dashboard", "--dashboard-address", "127.0.0.1:0"],
                                      stdout=log, stderr=log, start_new_session=True))
        yield address
    finally:
        for proc in reversed(procs):
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        log.close()


@pytest.mark.slow
def test_sweep_through_a_separate_scheduler_with_a_guard_stop(scheduler, tmp_path, capsys):
    """One point runs to the end, the other trips the speed guard: reported as such, never averaged."""
    path = tmp_path / "guard.toml"
    path.write_text('base = "smoke"\nreference = {"guards.max_speed_m_s" = 0.0}\n'
                    '[set]\n"protocol.run_s" = 0.05\n[axes]\n"guards.max_speed_m_s" = [0.0, 0.01]\n')
    assert sweep(path, "--scheduler", scheduler, "--out", tmp_path / "out") == 0
    captured = capsys.readouterr()
    assert "2 jobs (2 run now, 0 finished before): 1 ok, 1 guard stops, 0 failed" in captured.out
    assert "Dask dashboard: http://127.0.0.1:" in captured.err
    ok, stopped = json.loads((tmp_path / "out" / "results.json").read_text())
    assert ok["outcome"] == "ok" and stopped["outcome"] == "guard stop"
    assert stopped["diagnosis"].startswith("speed guard:") and "percent_mixed_at_13_rev.quadrants" not in stopped
    assert (tmp_path / "out" / stopped["run"]).with_suffix(".json").is_file()  # a guard stop is a finished job
    points = json.loads((tmp_path / "out" / "points.json").read_text())
    rows = {(r["guards.max_speed_m_s"], r["measure"]): r for r in points}
    assert rows[(0.01, "wall_s")]["n"] == 0 and rows[(0.01, "wall_s")]["guard_stops"] == 1
    assert rows[(0.01, "wall_s")]["mean"] is None and rows[(0.0, "wall_s")]["n"] == 1


@pytest.mark.slow
def test_a_guard_stop_goes_on_from_its_checkpoint_under_a_wider_guard(scheduler, tmp_path, monkeypatch, capsys):
    """At 400 rpm the blade throws a sphere past 0.8 m/s just after the first checkpoint (0.05 s); at
    187 rpm none goes that fast. The same sweep again runs nothing; with the guard widened, only the
    stopped job runs again, on from its checkpoint, to the end, and the finished job is not touched."""
    path, out = tmp_path / "guard.toml", tmp_path / "out"
    text = 'base = "smoke"\n[set]\n"protocol.run_s" = 0.05\n"guards.max_speed_m_s" = {}\n[axes]\n"impeller.rpm" = [187.0, 400.0]\n'
    path.write_text(text.format(0.8))
    assert sweep(path, "--scheduler", scheduler, "--out", out) == 0
    assert "2 jobs (2 run now, 0 finished before): 1 ok, 1 guard stops, 0 failed" in capsys.readouterr().out
    ok, stopped = json.loads((out / "results.json").read_text())
    assert stopped["outcome"] == "guard stop" and stopped["diagnosis"].startswith("speed guard:")
    kept = (out / ok["run"]).stat().st_mtime_ns
    with monkeypatch.context() as m:
        m.setattr(mixerlab.studies.sweep, "_client", _no_cluster)
        assert sweep(path, "--out", out) == 0  # the same guards: a guard stop is a finished job
    assert "2 jobs (0 run now, 2 finished before): 1 ok, 1 guard stops" in capsys.readouterr().out
    checkpoint = int(load_checkpoint((out / stopped["run"]).with_suffix(".ckpt.h5"), arrays=False)[1]["state"]["steps"])
    path.write_text(text.format(0.0))  # 0: ten times the tip speed
    assert sweep(path, "--scheduler", scheduler, "--out", out) == 0
    assert "2 jobs (1 run now, 1 finished before): 2 ok, 0 guard stops, 0 failed" in capsys.readouterr().out
    ok_again, resumed = json.loads((out / "results.json").read_text())
    assert ok_again == ok and (out / ok["run"]).stat().st_mtime_ns == kept
    assert resumed["outcome"] == "ok" and 0 < checkpoint == resumed["resumed_from_step"]
    assert run_is_complete(out / resumed["run"]) and resumed["steps"] > stopped["steps"]


@pytest.mark.slow
def test_a_local_cluster_runs_its_workers_with_dasks_samplers_quiet():
    """The worker processes, where Dask's profiler and monitors run, get QUIET; the caller's config
    is left as it was."""
    import dask
    import dask.distributed  # noqa: F401  (its config's defaults)
    from mixerlab.studies.sweep import QUIET, _client

    before = {k: dask.config.get(k) for k in QUIET}
    with _client(None, 1) as client:
        seen = client.run(lambda: {k: dask.config.get(k) for k in QUIET})
    assert list(seen.values()) == [QUIET] and before != QUIET
    assert {k: dask.config.get(k) for k in QUIET} == before


BAD = {
    "unknown key": ('base = "smoke"\nsedes = 2\n', "unknown key 'sedes'; allowed: base, seeds"),
    "empty axis": ('base = "smoke"\n[axes]\n"impeller.rpm" = []\n', "axis 'impeller.rpm' is empty"),
    "no such preset": ('base = "no-such-preset"\n', "base: preset: file 'no-such-preset' not found"),
    "not a config key": ('base = "smoke"\n[axes]\n"numerics.dt_fractoin" = [0.05]\n',
                         "point numerics.dt_fractoin=0.05: ", "unknown key 'numerics.dt_fractoin'"),
    "one bad point": ('base = "smoke"\n[axes]\n"numerics.dt_fraction" = [0.05, 0.5]\n',
                      "point numerics.dt_fraction=0.5: ", "'numerics.dt_fraction' = 0.5"),
    "seed as an axis": ('base = "smoke"\ncombine = "zip"\n[axes]\n"impeller.rpm" = [100.0, 150.0]\n'
                            '"seed" = [1]\n', "[axes] 'seed': set by the sweep itself"),
    "zip lengths": ('base = "smoke"\ncombine = "zip"\n[axes]\n"impeller.rpm" = [100.0, 150.0]\n'
                    '"numerics.dt_fraction" = [0.05]\n', "needs axes of one length; got 'impeller.rpm' 2"),
    "no seeds": ('base = "smoke"\nseeds = 0\n', "'seeds' = 0 must be a whole number >= 1"),
    "reference off the grid": ('base = "smoke"\nreference = {"impeller.rpm" = 90.0}\n[axes]\n'
                               '"impeller.rpm" = [100.0]\n', "reference impeller.rpm=90.0 is not a point"),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_sweep_file_is_one_line_exit_2_and_starts_nothing(case, tmp_path, monkeypatch, capsys):
    text, *wanted = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    monkeypatch.setattr(mixerlab.studies.sweep, "_client", _no_cluster)
    assert sweep(path, "--out", tmp_path / "out") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mixerlab sweep: ") and all(w in err[0] for w in wanted), err
    assert not (tmp_path / "out").exists()


def test_t_quantile_matches_closed_forms():
    assert t_quantile(0.975, 1) == pytest.approx(math.tan(0.475 * math.pi), rel=1e-12)  # Cauchy
    assert t_quantile(0.975, 2) == pytest.approx(0.95 * math.sqrt(2 / (1 - 0.95**2)), rel=1e-12)
    a = 4 * 0.995 * 0.005  # df = 4: t = 2 sqrt(cos(acos(sqrt(a)) / 3) / sqrt(a) - 1)
    exact = 2 * math.sqrt(math.cos(math.acos(math.sqrt(a)) / 3) / math.sqrt(a) - 1)
    assert t_quantile(0.995, 4) == pytest.approx(exact, rel=1e-12)
    assert t_quantile(0.025, 7.5) == pytest.approx(-t_quantile(0.975, 7.5), rel=1e-12)
    assert t_quantile(0.975, 1e7) == pytest.approx(1.959964, abs=1e-5)  # the normal limit


def test_mean_interval_and_welch_difference_against_known_values():
    s = mean_interval([1.0, 2.0, 3.0, 4.0, 5.0])  # t(0.975, 4) = 2.776445105
    assert (s.n, s.mean, s.sd) == (5, 3.0, pytest.approx(math.sqrt(2.5)))
    half = 2.776445105 * math.sqrt(2.5 / 5)
    assert (s.low, s.high) == (pytest.approx(3 - half), pytest.approx(3 + half))
    assert math.isnan(mean_interval([1.0]).low)
    d = welch_difference([1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 6.0, 8.0, 10.0])  # R: t.test(...) df 5.5208, CI below
    assert (d.diff, d.df) == (-3.5, pytest.approx(5.5208, abs=1e-4))
    assert (d.low, d.high) == (pytest.approx(-7.385368, abs=1e-6), pytest.approx(0.385368, abs=1e-6))
    assert not d.counts
    assert welch_difference([10.0, 11.0, 12.0], [1.0, 2.0, 3.0]).counts


DRAWS = 4000  # binomial se of a 95 % coverage: sqrt(0.95 0.05 / 4000) = 0.0034; of a 2.5 % tail: 0.0025


@pytest.mark.parametrize("n", [3, 10])
def test_the_t_interval_covers_the_mean_95_percent_of_the_time(n):
    """4000 samples of n from N(2, 0.5^2) (fixed seed): the 95 % interval holds 2 in 95 % of them and
    misses 2.5 % on each side, within 4 binomial se (0.014, 0.010; a correct interval fails that with
    probability 6e-5 over seeds). Exact coverages of wrong intervals: z for t 81 % (n 3) and 92 %
    (n 10), sd with divisor n 93 % (n 3); shifted by half its se, 5.6 % of misses above (n 10)."""
    rng = np.random.default_rng(26 + n)
    below = above = 0
    for sample in rng.normal(2.0, 0.5, (DRAWS, n)):
        s = mean_interval(sample.tolist())
        below += s.high < 2.0
        above += s.low > 2.0
    assert 1 - (below + above) / DRAWS == pytest.approx(0.95, abs=4 * math.sqrt(0.95 * 0.05 / DRAWS))
    assert below / DRAWS == pytest.approx(0.025, abs=4 * math.sqrt(0.025 * 0.975 / DRAWS))
    assert above / DRAWS == pytest.approx(0.025, abs=4 * math.sqrt(0.025 * 0.975 / DRAWS))


def test_the_welch_interval_covers_a_known_difference():
    """4000 pairs: 4 values from N(1.5, 3^2) and 10 from N(0, 1) (the small sample the noisy one), true
    difference 1.5. Welch's interval is approximate: its coverage here is 0.9415 (4e5 pairs, vectorised
    apart from the project's code), asserted within 4 binomial se (0.014), a range that holds 0.95.
    The same 4e5 pairs cover 0.895 with df = n_a + n_b - 2, 0.868 with z, 0.803 with a pooled sd."""
    rng = np.random.default_rng(2026)
    a, b = rng.normal(1.5, 3.0, (DRAWS, 4)), rng.normal(0.0, 1.0, (DRAWS, 10))
    below = above = 0
    for x, y in zip(a, b):
        d = welch_difference(x.tolist(), y.tolist())
        below += d.high < 1.5
        above += d.low > 1.5
    assert 1 - (below + above) / DRAWS == pytest.approx(0.9415, abs=4 * math.sqrt(0.95 * 0.05 / DRAWS))
    assert below / DRAWS == pytest.approx(above / DRAWS, abs=4 * math.sqrt(2 * 0.03 / DRAWS))  # symmetric misses


def test_points_leave_guard_stops_out_of_the_averages():
    sweep_ = Sweep(Path("s.toml"), Path("smoke.toml"), 3, "cross", {}, {"impeller.rpm": [100.0, 150.0]},
                   {"impeller.rpm": 100.0})
    records = [{"impeller.rpm": 100.0, "seed": k, "outcome": "ok", "wall_s": 1.0, "mixed": m}
               for k, m in ((1, 50.0), (2, 52.0), (3, 54.0))]
    records += [{"impeller.rpm": 150.0, "seed": 1, "outcome": "ok", "wall_s": 1.0, "mixed": 60.0},
                {"impeller.rpm": 150.0, "seed": 2, "outcome": "ok", "wall_s": 1.0, "mixed": 62.0},
                {"impeller.rpm": 150.0, "seed": 3, "outcome": "guard stop", "wall_s": 1.0, "mixed": 1e9}]
    rows = {(r["impeller.rpm"], r["measure"]): r for r in point_rows(sweep_, records)}
    fast, slow = rows[(150.0, "mixed")], rows[(100.0, "mixed")]
    assert (fast["n"], fast["guard_stops"], fast["mean"]) == (2, 1, 61.0)
    # t intervals of [60, 62] (sd sqrt 2, t(0.975, 1) = tan(0.475 pi)) and [50, 52, 54] (sd 2, t(0.975, 2)
    # = 0.95 sqrt(2 / (1 - 0.95^2)), closed forms as in test_t_quantile_matches_closed_forms)
    assert (fast["ci95_low"], fast["ci95_high"]) == (pytest.approx(61 - math.tan(0.475 * math.pi)),
                                                     pytest.approx(61 + math.tan(0.475 * math.pi)))
    half = 0.95 * math.sqrt(2 / (1 - 0.95**2)) * 2 / math.sqrt(3)
    assert (slow["ci95_low"], slow["ci95_high"]) == (pytest.approx(52 - half), pytest.approx(52 + half))
    # Welch of [60, 62] - [50, 52, 54]: se^2 = 1 + 4/3, df = 49/17, t(0.975, 49/17) = 3.257208 (scipy);
    # the guard stop's 1e9 left in would put the mean near 3e8 and the interval around it
    half = 3.257208125478903 * math.sqrt(7 / 3)
    assert fast["diff"] == 9.0 and fast["counts"] is True
    assert (fast["diff_ci95_low"], fast["diff_ci95_high"]) == (pytest.approx(9 - half), pytest.approx(9 + half))
    assert slow["reference"] and "diff" not in slow
    assert {m for _, m in rows} == {"wall_s", "particle_steps_per_s", "mixed"}  # the axis and the seed are settings
