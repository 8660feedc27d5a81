"""`mixerlab status`: a run file's standing (complete, running, stopped and resumable, guard stop), its
rate from the wall_s series the runner records, the guard stop kept in the run file, and the largest
overlap a report names."""
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mixerlab.io import RunWriter, load_checkpoint, mark_stopped, read_run
from mixerlab.model.frame import Frame
from mixerlab.runner.status import run_status
from mixerlab.settings.config import Config
from mixerlab.report.measures import analyze_run
from mixerlab.report.reproduction import analyze

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)

PRESETS = Path(__file__).resolve().parent.parent / "presets"
SMOKE = str(PRESETS / "smoke.toml")
ENV = dict(os.environ, ENABLE_TAICHI_HEADER_PRINT="false")
MIXERLAB = [sys.executable, "-m", "mixerlab.cli"]


def _mixerlab(*argv) -> subprocess.CompletedProcess:
    return subprocess.run([*MIXERLAB, *map(str, argv)], env=ENV, capture_output=True, text=True, timeout=300)


def _status(*paths: Path) -> list[dict]:
    done = _mixerlab("status", *paths, "--json")
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def _frames(path: Path) -> int:
    try:
        return read_run(path).n_frames
    except (OSError, ValueError, KeyError):  # not created yet
        return 0


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> tuple[Path, float]:
    """The smoke preset run to its end, and the wall time [s] its process took."""
    out = tmp_path_factory.mktemp("finished") / "smoke.h5"
    start = time.monotonic()
    done = _mixerlab("run", SMOKE, "--out", out, "--quiet", "--no-bed-cache")
    assert done.returncode == 0, done.stderr
    return out, time.monotonic() - start


def test_a_finished_run_is_complete_and_its_rate_comes_from_its_wall_times(finished):
    out, process_s = finished
    run = read_run(out)
    wall = run.observables["wall_s"]
    assert np.isfinite(wall).all() and (np.diff(wall) >= 0).all()
    assert 0 < wall[-1] < process_s  # the stepping is part of the process's life
    (row,) = _status(out)
    assert (row["state"], row["stage"], row["percent_done"], row["remaining_s"]) == ("complete", "run", 100.0, 0.0)
    assert row["steps"] == row["end_steps"] == run.steps[-1] and row["particles"] == run.n_particles
    last = slice(-20, None)
    rates = np.diff(run.steps[last]) / np.diff(wall[last])
    assert row["steps_per_s"] == pytest.approx(np.median(rates), rel=1e-12)
    assert row["particle_steps_per_s"] == pytest.approx(row["steps_per_s"] * run.n_particles, rel=1e-12)
    summary = analyze(out, out.parent / "report")  # the report names the run's largest overlap and when
    k = int(np.argmax(run.observables["max_overlap"]))
    peak = (summary["max_overlap_fraction"], summary["max_overlap_t_s"])
    assert peak == (run.observables["max_overlap"][k], run.times[k])
    assert 0 < summary["max_overlap_fraction"] < 0.1  # the smoke preset's guard would have stopped it at 10 %
    assert (f"largest overlap of the run: {100 * summary['max_overlap_fraction']:.1f} % of a contact diameter"
            in (out.parent / "report" / "report.md").read_text())
    table = _mixerlab("status", out)
    assert table.returncode == 0 and f"| {out} | complete | run | 0.230 of 0.230 | 100.0 % |" in table.stdout


def test_an_hours_pause_within_the_last_frames_leaves_the_rate_alone(tmp_path):
    """A run file written at 200 steps a wall second, 100 steps a frame, paused for an hour between
    two of its last 20 frames (as `kill -STOP` pauses a run while CI runs: the wall clock runs on)."""
    path, n = tmp_path / "paused.h5", 50
    wall = 0.5 * np.arange(30) + np.where(np.arange(30) >= 25, 3600.0, 0.0)
    with RunWriter(path, radius=np.full(n, 0.0015), parameters=Config.from_toml(SMOKE).to_dict(), provenance={},
                   observables=["stage", "wall_s"]) as writer:
        for k in range(30):
            zeros = np.zeros((n, 3))
            writer.write_frame(Frame(t=k * 100 * 1e-5, step=k * 100, x=zeros, v=zeros, omega=zeros,
                                     radius=np.full(n, 0.0015), labels=np.zeros(n, np.int32), impeller_angle=0.0,
                                     rpm=0.0), {"stage": 0.0, "wall_s": float(wall[k])})
    status = run_status(path)
    assert status.steps_per_s == pytest.approx(200.0, rel=1e-12)
    assert status.remaining_s == pytest.approx((status.end_steps - 2900) / 200.0, rel=1e-12)


def test_running_then_stopped_and_resumed_with_its_wall_time_carried_on(tmp_path):
    """While it runs it is 'running' (by its PID); after SIGINT 'stopped' at its checkpoint, with the
    rest of the protocol's steps at its rate still to go; resumed, its wall time goes on from there."""
    out = tmp_path / "smoke.h5"
    longer = ["--set", "protocol.run_s=0.6"]  # about 7 s of stepping left at frame 6: the signal comes mid-run
    proc = subprocess.Popen([*MIXERLAB, "run", SMOKE, "--out", str(out), "--quiet", "--no-bed-cache", *longer],
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while _frames(out) < 6:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.02)
    (running,) = _status(out)
    assert proc.poll() is None, "the run ended before the signal was sent: give it a longer protocol.run_s"
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    assert running["state"] == "running" and running["detail"] == f"written by process {proc.pid}"

    (stopped,) = _status(out)
    meta = load_checkpoint(out.with_suffix(".ckpt.h5"))[1]
    assert stopped["state"] == "stopped" and f"t = {meta['state']['t']:.3f} s" in stopped["detail"]
    assert 0 < stopped["percent_done"] < 100
    assert stopped["remaining_s"] == pytest.approx((stopped["end_steps"] - stopped["steps"]) / stopped["steps_per_s"])

    kept = read_run(out)
    assert _mixerlab("run", SMOKE, "--out", out, "--resume", "--quiet", "--no-bed-cache", *longer).returncode == 0
    resumed = read_run(out)
    assert stopped["end_steps"] == resumed.steps[-1]  # the end it foretold is where the run ended
    wall, n = resumed.observables["wall_s"], kept.n_frames  # SIGINT checkpoints at once: after the last frame
    np.testing.assert_array_equal(wall[:n], kept.observables["wall_s"])  # the frames up to it are kept
    assert (np.diff(wall) >= 0).all() and resumed.n_frames > n  # the resumed ones go on from its wall time
    assert _status(out)[0]["state"] == "complete"

    out.with_suffix(".ckpt.h5").unlink()  # a file cut short with no checkpoint: start again
    (orphan,) = _status(_truncated_copy(out, tmp_path / "cut.h5", frames=5))
    assert orphan["state"] == "stopped, no checkpoint" and math.isfinite(orphan["steps_per_s"])


def _truncated_copy(src: Path, dst: Path, frames: int) -> Path:
    """A copy of src with only its first frames (as a run killed early leaves it)."""
    run = read_run(src)
    with RunWriter(dst, radius=run.radius, parameters=run.parameters, provenance={},
                   observables=list(run.observables)) as w:
        for k in range(frames):
            w.write_frame(run.frame(k), {name: series[k] for name, series in run.observables.items()})
    return dst


def test_a_guard_stop_is_kept_in_the_run_file_with_its_diagnosis(tmp_path):
    """status and analyze say a guard stopped the run, and why; a resume takes the record away."""
    out = tmp_path / "rpm1000.h5"
    done = _mixerlab("run", PRESETS / "hard" / "rpm-1000.toml", "--out", out, "--quiet", "--no-bed-cache")
    assert done.returncode == 1 and "overlap guard:" in done.stderr
    run = read_run(out)
    assert run.stop["diagnosis"] in done.stderr and "overlap guard:" in run.stop["diagnosis"]
    assert run.stop["step"] >= run.steps[-1] and run.stop["t"] >= run.times[-1]  # at or after its last good frame
    (row,) = _status(out)
    assert row["state"] == "guard stop" and run.stop["diagnosis"] in row["detail"]
    assert "by a stability guard: overlap guard:" in analyze_run(out).status

    with RunWriter.append_to(out):  # what --resume does first (with a wider guard, say)
        pass
    assert read_run(out).stop is None


def test_mark_stopped_on_a_closed_file_and_bad_input(tmp_path, finished):
    copy = _truncated_copy(finished[0], tmp_path / "copy.h5", frames=3)
    mark_stopped(copy, 0.01, 500, "overlap guard: a made-up diagnosis")
    assert read_run(copy).stop == {"t": 0.01, "step": 500, "diagnosis": "overlap guard: a made-up diagnosis"}
    assert [row["path"] for row in _status(finished[0].parent)] == [str(finished[0])]  # a folder: its run files
    (tmp_path / "empty").mkdir()
    empty = _mixerlab("status", tmp_path / "empty")
    assert empty.returncode == 2 and empty.stderr.count("\n") == 1 and "has no run files" in empty.stderr
    checkpoint = _mixerlab("status", finished[0].with_suffix(".ckpt.h5"))  # an HDF5 file, not a run file
    assert checkpoint.returncode == 2 and checkpoint.stderr.count("\n") == 1
    assert "cannot be read: " in checkpoint.stderr and "is not a MixerLab run file" in checkpoint.stderr
    missing = _mixerlab("status", finished[0], tmp_path / "nope.h5")
    assert missing.returncode == 2 and missing.stdout == ""
    nope = tmp_path / "nope.h5"
    assert missing.stderr == f"mixerlab status: run file '{nope}' not found (give the .h5 written by mixerlab run)\n"
