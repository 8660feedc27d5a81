import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from mixerlab.model.frame import Frame
from mixerlab.io import writer as writer_module
from mixerlab.io.lock import RunFileLocked
from mixerlab.io.repair import rebuild_run
from mixerlab.io.runfile import count_frames, per_frame_datasets, read_run, run_provenance
from mixerlab.io.writer import RunWriter, clear_writer_flags

N = 4
RADIUS = np.linspace(1e-3, 2e-3, N)
PARAMS = {"mixer": {"rpm": 60.0, "blades": 4, "name": "paddle", "spin_up": True},
          "dt": 1e-5, "seed_list": [1, 2, 3], "phases": ["fill", "mix"], "note": None,
          "table": [[1, 2], [3, 4]], "empty": []}
PROV = {"version": "0.1.0", "git_hash": "abc123", "seed": 7, "precision": "f32",
        "command_line": ["mixerlab", "run", "cfg.toml"]}


def make_frame(k: int) -> Frame:
    """Deterministic frame k; the SIGKILL writer below builds exactly the same data."""
    x = (k + np.arange(3 * N, dtype=np.float64).reshape(N, 3)) * 0.5
    return Frame(t=0.01 * k, step=10 * k, x=x, v=-x, omega=2 * x, radius=RADIUS,
                 labels=((k + np.arange(N)) % 3).astype(np.int32), impeller_angle=0.1 * k, rpm=60.0 + k)


def write_run(path, n_frames, **kw):
    with RunWriter(path, radius=RADIUS, parameters=PARAMS, provenance=PROV, observables=["mix_index", "power"],
                   **kw) as w:
        for k in range(n_frames):
            w.write_frame(make_frame(k), {"mix_index": k / 10})


def assert_frames(run, ks):
    assert run.n_frames == len(ks)
    for i, k in enumerate(ks):
        got, want = run.frame(i), make_frame(k)
        for name in ("x", "v", "omega"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name).astype(np.float32))
        np.testing.assert_array_equal(got.labels, want.labels)
        assert (got.t, got.step, got.impeller_angle, got.rpm) == (want.t, want.step, want.impeller_angle, want.rpm)


def test_round_trip(tmp_path):
    path = tmp_path / "run.h5"
    write_run(path, 3)
    run = read_run(path)
    assert_frames(run, [0, 1, 2])
    assert run.positions.shape == run.velocities.shape == run.angular_velocities.shape == (3, N, 3)
    assert run.positions.dtype == np.float32 and run.labels.dtype == np.int32 and run.labels.shape == (3, N)
    np.testing.assert_array_equal(run.velocities, -run.positions)
    np.testing.assert_array_equal(run.labels_at(-1), make_frame(2).labels)
    np.testing.assert_array_equal(run.radius, RADIUS.astype(np.float32))
    assert run.steps.dtype == np.int64 and run.steps.tolist() == [0, 10, 20]
    assert run.times.dtype == np.float64 and run.times.tolist() == [0.0, 0.01, 0.02]
    assert run.impeller_angle.tolist() == [0.0, 0.1, 0.2] and run.rpm.tolist() == [60.0, 61.0, 62.0]
    assert set(run.observables) == {"mix_index", "power"}
    assert run.observables["mix_index"].tolist() == [0.0, 0.1, 0.2]
    assert np.isnan(run.observables["power"]).all()
    assert run.parameters == PARAMS and run.provenance == PROV
    assert [f.step for f in run.iter_frames()] == [0, 10, 20]
    with pytest.raises(IndexError):
        run.frame(3)

    with h5py.File(path, "r") as f:
        assert f["h5md"].attrs["version"].tolist() == [1, 1]
        assert f["h5md/creator"].attrs["name"] == "mixerlab" and f["h5md/creator"].attrs["version"] == "0.1.0"
        assert f.attrs["git_hash"] == "abc123" and f.attrs["seed"] == 7
        assert list(f.attrs["command_line"]) == PROV["command_line"]
        pos = f["particles/all/position/value"]
        assert (pos.chunks, pos.maxshape, pos.compression) == ((1, N, 3), (None, N, 3), None)
        assert pos.attrs["unit"] == "m"
        assert f["particles/all/label/value"].chunks == (1, N)
        assert f["particles/all/velocity/step"] == f["particles/all/position/step"]  # shared (hard link)
        assert f["observables/rpm/time"].shape == (3,)
        mixer = f["parameters/mixer"].attrs
        assert (mixer["rpm"], mixer["blades"], mixer["name"], mixer["spin_up"]) == (60.0, 4, "paddle", True)
        assert f["parameters"].attrs["seed_list"].tolist() == [1, 2, 3]


def test_write_frame_rejects_bad_input(tmp_path):
    with RunWriter(tmp_path / "run.h5", radius=RADIUS, parameters={}, provenance={}, observables=["m"]) as w:
        with pytest.raises(ValueError, match="unknown observables"):
            w.write_frame(make_frame(0), {"nope": 1.0})
        bad = make_frame(0)
        with pytest.raises(ValueError, match="frame.x"):
            w.write_frame(Frame(**{**bad.__dict__, "x": bad.x[:2]}))
        assert w.n_frames == 0
    assert read_run(tmp_path / "run.h5").n_frames == 0


def test_overwrite_refused_then_allowed(tmp_path):
    path = tmp_path / "run.h5"
    write_run(path, 2)
    before, mtime = path.read_bytes(), path.stat().st_mtime_ns
    with pytest.raises(FileExistsError) as err:
        write_run(path, 1)
    msg = str(err.value)
    assert str(path) in msg and "--overwrite" in msg and "--resume" in msg and "\n" not in msg
    assert path.read_bytes() == before and path.stat().st_mtime_ns == mtime
    write_run(path, 1, overwrite=True)
    assert read_run(path).n_frames == 1


def test_append_continues(tmp_path):
    path = tmp_path / "run.h5"
    write_run(path, 2)
    with RunWriter.append_to(path) as w:
        assert w.n_frames == 2 and w.observables == ["mix_index", "power"]
        for k in (2, 3):
            w.write_frame(make_frame(k), {"mix_index": k / 10})
    run = read_run(path)
    assert_frames(run, [0, 1, 2, 3])
    assert run.observables["mix_index"].tolist() == [0.0, 0.1, 0.2, 0.3]
    # resuming from the checkpoint at step 10 drops the frames recorded after it
    with RunWriter.append_to(path, after_step=10) as w:
        assert w.n_frames == 2
        w.write_frame(make_frame(2), {"mix_index": 0.2})
    assert_frames(read_run(path), [0, 1, 2])


def test_not_a_run_file(tmp_path):
    other = tmp_path / "other.h5"
    with h5py.File(other, "w", libver="latest") as f:
        f["x"] = [1]
    text = tmp_path / "notes.txt"
    text.write_text("hello, this is not hdf5 at all........................")
    with pytest.raises(ValueError, match="not a MixerLab run file"):
        read_run(other)
    with pytest.raises(ValueError, match="not a MixerLab run file"):
        RunWriter.append_to(other)
    with pytest.raises(ValueError, match="not an HDF5 file"):
        RunWriter.append_to(text)


WRITER = """
import sys, time
sys.path.insert(0, {tests!r})
from test_io_runfile import RADIUS, PARAMS, PROV, make_frame
from mixerlab.io.writer import RunWriter
w = RunWriter({path!r}, radius=RADIUS, parameters=PARAMS, provenance=PROV, observables=["mix_index", "power"])
k = 0
while True:
    w.write_frame(make_frame(k), {{"mix_index": k / 10}})
    k += 1
    time.sleep(0.005)
"""


def test_sigkill_leaves_readable_file(tmp_path):
    path = tmp_path / "run.h5"
    tests = Path(__file__).resolve().parent
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tests.parent), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", WRITER.format(tests=str(tests), path=str(path))], env=env)
    try:
        deadline = time.monotonic() + 30
        while True:
            assert proc.poll() is None, "writer died"
            assert time.monotonic() < deadline, "writer produced no frames"
            try:
                if path.exists() and read_run(path).n_frames >= 3:
                    break
            except (OSError, KeyError, ValueError):  # file still being created
                pass
            time.sleep(0.02)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    run = read_run(path)
    assert run.n_frames >= 3
    assert_frames(run, range(run.n_frames))
    assert run.observables["mix_index"].tolist() == [k / 10 for k in range(run.n_frames)]
    with h5py.File(path, "r", swmr=True) as f:  # plain h5py, as an SWMR reader
        assert f["particles/all/position/value"].shape[0] >= run.n_frames
    clear_writer_flags(path)
    with h5py.File(path, "r") as f:  # and, once the flags are cleared, as anyone
        assert f["particles/all/position/value"].shape[0] >= run.n_frames
    with RunWriter.append_to(path) as w:  # resume after the crash
        w.write_frame(make_frame(run.n_frames), {"mix_index": run.n_frames / 10})
    assert_frames(read_run(path), range(run.n_frames + 1))


def test_partial_frame_is_ignored_then_dropped_on_append(tmp_path):
    """A kill between two resizes leaves some datasets one row longer: that frame is not complete."""
    path = tmp_path / "run.h5"
    write_run(path, 2)
    with h5py.File(path, "r+", libver="latest") as f:
        for name in ("position", "velocity"):
            f[f"particles/all/{name}/value"].resize(3, axis=0)
    assert read_run(path).n_frames == 2
    with RunWriter.append_to(path) as w:
        w.write_frame(make_frame(2), {"mix_index": 0.2})
    assert_frames(read_run(path), [0, 1, 2])


LIMITED_WRITER = """
import errno, os, resource, sys
sys.path.insert(0, {tests!r})
from test_io_runfile import RADIUS, PARAMS, PROV, make_frame
from mixerlab.io.writer import RunWriter
w = RunWriter({path!r}, radius=RADIUS, parameters=PARAMS, provenance=PROV, observables=["mix_index", "power"])
limit = os.path.getsize({path!r}) + 100_000  # SIGXFSZ: Python ignores it, so writes past it get EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
try:
    for k in range(10**6):
        w.write_frame(make_frame(k), {{"mix_index": k / 10}})
except OSError as exc:
    assert exc.errno == errno.EFBIG, exc
    print(w.n_frames)
w.close()
"""


def test_a_write_failure_raises_once_and_keeps_the_complete_frames(tmp_path):
    """Past a file-size limit (a full disk is alike) write_frame raises OSError, close() is quiet, the
    process exits cleanly (HDF5 holds no data it cannot write: no crash at exit) and the frames stay."""
    path = tmp_path / "run.h5"
    tests = Path(__file__).resolve().parent
    script = LIMITED_WRITER.format(tests=str(tests), path=str(path))
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert (done.returncode, done.stderr) == (0, ""), done.stderr
    n = int(done.stdout)
    run = read_run(path)
    assert n >= 3 and run.n_frames in (n, n + 1)  # the frame being written may have reached the disk
    for k in range(n):
        got, want = run.frame(k), make_frame(k)
        assert got.step == want.step and got.x.tobytes() == want.x.astype(np.float32).tobytes()


def frame_ends(path) -> list[int]:
    """For each complete frame of a run file, the byte offset where the last of its data ends."""
    with h5py.File(path, "r", swmr=True) as f:
        series = per_frame_datasets(f)
        chunks = [[ds.id.get_chunk_info_by_coord((k, *[0] * (ds.ndim - 1))) for ds in series]
                  for k in range(count_frames(f))]
    return [max(c.byte_offset + c.size for c in frame) for frame in chunks]


def test_rebuild_run_keeps_the_frames_wholly_inside_a_truncated_file(tmp_path):
    path = tmp_path / "run.h5"
    write_run(path, 6)
    path.chmod(0o640)
    ends = frame_ends(path)
    os.truncate(path, ends[3])  # frames 4 and 5 are cut off
    with pytest.raises(OSError, match="truncated file"):
        RunWriter.append_to(path)
    assert run_provenance(path) == PROV
    assert rebuild_run(path, after_step=40) == 4
    assert_frames(read_run(path), range(4))
    assert read_run(path).observables["mix_index"].tolist() == [0.0, 0.1, 0.2, 0.3]
    assert (path.stat().st_mode & 0o777) == 0o640 and sorted(os.listdir(tmp_path)) == ["run.h5"]
    assert rebuild_run(path, after_step=15) == 2  # and only those up to the step given
    with RunWriter.append_to(path) as w:
        w.write_frame(make_frame(2), {"mix_index": 0.2})
    assert_frames(read_run(path), range(3))


def test_a_run_file_nothing_can_be_read_of_fails_at_once_and_is_left_alone(tmp_path):
    """Damaged metadata fails at once (an SWMR reader would retry it for hours), and nothing is written."""
    path = tmp_path / "run.h5"
    write_run(path, 3)
    os.truncate(path, 1000)
    before = path.read_bytes()
    with pytest.raises((OSError, RuntimeError, ValueError, KeyError)):
        run_provenance(path)
    with pytest.raises((OSError, RuntimeError, ValueError, KeyError)):
        rebuild_run(path, after_step=100)
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["run.h5"]


POLLER = """
import sys, time
from mixerlab.io.runfile import read_run
print("polling", flush=True)
while True:
    try:
        read_run(sys.argv[1])
    except (OSError, KeyError, ValueError):  # not there yet, or being replaced
        pass
"""

HOLDER = """
import sys, time
from mixerlab.io.runfile import open_run_h5
with open_run_h5(sys.argv[1]):
    print("open", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def _reader(script: str, *argv) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", script, *map(str, argv)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() in ("polling", "open")
    return proc


def test_a_reader_polling_the_path_never_breaks_the_creation_of_a_run_file(tmp_path):
    """HDF5 locks a file for each process that has it open, unless its writer is in SWMR mode: a new
    run file appears only once it is whole and in SWMR mode, so `status` or the lab polling it is harmless."""
    path = tmp_path / "run.h5"
    poller = _reader(POLLER, path)
    try:
        for k in range(60):
            write_run(path, 2, overwrite=True)
            assert_frames(read_run(path), range(2))
    finally:
        poller.kill()
        poller.wait()
    assert [p.name for p in tmp_path.iterdir()] == ["run.h5"]  # no temporaries left


def test_resume_waits_for_a_reader_to_close_the_file_and_refuses_in_one_line_if_it_never_does(tmp_path, monkeypatch):
    path = tmp_path / "run.h5"
    write_run(path, 3)
    holder = _reader(HOLDER, path, 2.0)
    start = time.monotonic()
    with RunWriter.append_to(path) as w:  # it waits for the reader to let go (within READERS_WAIT_S)
        w.write_frame(make_frame(3), {"mix_index": 0.3})
    assert time.monotonic() - start >= 1.0 and holder.wait(timeout=10) == 0 and read_run(path).n_frames == 4

    monkeypatch.setattr(writer_module, "READERS_WAIT_S", 0.5)
    before = path.read_bytes()
    holder = _reader(HOLDER, path, 30.0)
    try:
        with pytest.raises(RunFileLocked) as err:
            RunWriter.append_to(path)
    finally:
        holder.kill()
        holder.wait()
    assert str(err.value) == (f"'{path}' is held open by another process for over 0.5 s (a reader: mixerlab analyze, "
                              f"the lab or a notebook); close it, then run again")
    assert path.read_bytes() == before  # nothing changed
