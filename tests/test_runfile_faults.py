"""Faults around a run file, injected into real `mixerlab run` processes: a second writer, a stale lock,
a file-size limit or a full disk, a run file truncated by hand, and checkpoint temporaries a kill left."""
import os
import resource
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mixerlab.io import RunFileLocked, RunLock, load_checkpoint, read_run
from test_cli_run import COMMAND, ENV, QUIET, SMOKE, _frames, _wait_until, assert_same_end_state, assert_same_run
from test_io_runfile import frame_ends

LONG = ["--set", "protocol.run_s=30"]  # minutes of stepping: still running while the test looks at it


@pytest.fixture(scope="module")
def env(tmp_path_factory) -> dict:
    """ENV with a Taichi kernel cache of its own: a run under a file-size limit must not write (truncated)
    kernels into the shared one, and no other process's Taichi holds its lock."""
    return dict(ENV, TI_OFFLINE_CACHE_FILE_PATH=str(tmp_path_factory.mktemp("taichi-cache")))


@pytest.fixture(scope="module")
def reference(tmp_path_factory, env) -> Path:
    """The smoke preset's whole protocol, uninterrupted (it also fills the private kernel cache)."""
    out = tmp_path_factory.mktemp("reference") / "run.h5"
    done = _run(env, SMOKE, "--out", out, *QUIET)
    assert done.returncode == 0, done.stderr
    return out


def _run(env: dict, *argv, limit: int | None = None) -> subprocess.CompletedProcess:
    """`mixerlab run ARGV`, with files limited to limit bytes if given (RLIMIT_FSIZE, SIGXFSZ ignored: EFBIG)."""
    def limited() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run([*COMMAND, *map(str, argv)], env=env, capture_output=True, text=True, timeout=600,
                          preexec_fn=limited if limit else None)


def _spawn(env: dict, out: Path, *argv) -> subprocess.Popen:
    return subprocess.Popen([*COMMAND, SMOKE, "--out", str(out), *QUIET, *argv], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _one_line(err: str) -> str:
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def _kept(out: Path) -> str:
    """The end of the one line of a write failure after the checkpoint of out."""
    return (f"; kept: the checkpoint {out.with_suffix('.ckpt.h5')} at {_checkpoint_time(out)} "
            f"(continue with --resume once there is room)\n")


def _copy_run(source: Path, directory: Path, name: str | None = None) -> Path:
    """Copy a run file and its checkpoint into directory (as NAME.h5 and NAME.ckpt.h5); the new run file."""
    out = directory / (name or source.name)
    shutil.copy(source, out)
    shutil.copy(source.with_suffix(".ckpt.h5"), out.with_suffix(".ckpt.h5"))
    return out


def _checkpoint_time(out: Path) -> str:
    return f"t = {load_checkpoint(out.with_suffix('.ckpt.h5'))[1]['state']['t']:.3f} s"


# ----- 1. one writer per run file ---------------------------------------------------------------
@pytest.mark.slow
def test_a_second_writer_is_refused_while_the_first_runs_and_destroys_nothing(env, tmp_path):
    out, lock = tmp_path / "E.h5", tmp_path / ".E.h5.lock"
    ckpt = out.with_suffix(".ckpt.h5")
    first = _spawn(env, out, *LONG)
    try:
        _wait_until(ckpt.exists, first)
        assert lock.read_text().split() == [str(first.pid), socket.gethostname()]
        leftover = tmp_path / ".E.ckpt.h5.k1ll3d_1.tmp"  # only the holder of the lock may remove it
        leftover.touch()
        inode = out.stat().st_ino
        want = (f"mixerlab run: '{out}' is being written by process {first.pid} (lock .E.h5.lock); "
                f"wait for it or stop it\n")
        for extra in (["--overwrite"], ["--resume"], []):
            done = _run(env, SMOKE, "--out", out, *QUIET, *LONG, *extra)
            assert (done.returncode, done.stderr) == (2, want), extra
        assert out.stat().st_ino == inode and ckpt.is_file() and leftover.exists()
        n = _frames(out)
        _wait_until(lambda: _frames(out) > n + 1, first)  # the first run goes on undisturbed
    finally:
        first.send_signal(signal.SIGINT)
        code = first.wait(timeout=120)
    assert code == 130 and not lock.exists()
    run = read_run(out)
    assert run.steps[0] == 0 and (np.diff(run.steps) > 0).all()


HOLDER = """
import sys, time
from mixerlab.io import RunLock
with RunLock(sys.argv[1]):
    print("locked", flush=True)
    time.sleep(120)
"""


@pytest.mark.slow
def test_the_lock_of_a_dead_process_is_taken_over(env, tmp_path):
    out, lock = tmp_path / "E.h5", tmp_path / ".E.h5.lock"
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(out)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline() == "locked\n"
    with pytest.raises(RunFileLocked, match=rf"'{out}' is being written by process {holder.pid} \(lock .E.h5.lock\)"):
        with RunLock(out):
            pass
    holder.kill()  # SIGKILL: no clean-up, the lock file stays, the kernel drops the flock
    holder.wait()
    assert lock.read_text().split()[0] == str(holder.pid)
    with RunLock(out):
        assert lock.read_text() == f"{os.getpid()} {socket.gethostname()}\n"
    assert not lock.exists()
    lock.write_text(f"{holder.pid} {socket.gethostname()}\n")  # and a whole run over a stale lock file
    done = _run(env, SMOKE, "--out", out, *QUIET)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert not lock.exists() and read_run(out).n_frames > 2


# ----- 2. write failures --------------------------------------------------------------------------
@pytest.mark.slow
def test_a_file_size_limit_mid_run_ends_with_one_line_and_resume_finishes_bit_for_bit(reference, env, tmp_path):
    limit = int(0.75 * reference.stat().st_size)
    assert reference.with_suffix(".ckpt.h5").stat().st_size < limit  # the checkpoints still fit
    out = tmp_path / "E.h5"
    done = _run(env, SMOKE, "--out", out, *QUIET, limit=limit)
    assert done.returncode == 1
    assert _one_line(done.stderr) == f"mixerlab run: cannot write '{out}': [Errno 27] File too large" + _kept(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["E.ckpt.h5", "E.h5", "E.xdmf"]  # no temporary, no lock
    resumed = _run(env, SMOKE, "--out", out, "--resume", *QUIET)
    assert resumed.returncode == 0, resumed.stderr
    assert_same_run(out, reference)
    assert_same_end_state(out, reference)


@pytest.mark.usefixtures("reference")  # a filled private kernel cache: no kernel to write under the limit
def test_a_run_file_that_cannot_be_created_ends_with_one_line_and_leaves_nothing(env, tmp_path):
    out = tmp_path / "E.h5"
    done = _run(env, SMOKE, "--out", out, *QUIET, limit=4096)  # the lock file fits, the run file does not
    assert done.returncode == 1
    assert _one_line(done.stderr) == (f"mixerlab run: cannot write '{out}': [Errno 27] File too large; kept: no "
                                      f"checkpoint to continue from (start the run again with --overwrite once there "
                                      f"is room)\n")
    assert list(tmp_path.iterdir()) == []


@pytest.fixture
def small_disk(tmp_path):
    """A factory mounting a tmpfs of the given size [bytes] on a fresh folder (skips where mount is refused)."""
    mounted = []

    def mount(size: int) -> Path:
        folder = tmp_path / f"disk{len(mounted)}"
        folder.mkdir()
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                              capture_output=True, text=True)
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip() or done.returncode})")
        mounted.append(folder)
        return folder

    yield mount
    for folder in mounted:
        subprocess.run(["umount", str(folder)], check=True)


def _fill(disk: Path) -> Path:
    """Fill the disk with a ballast file, up to its last byte; returns the ballast."""
    ballast = disk / "ballast"
    with open(ballast, "wb", buffering=0) as fh:
        for block in (1 << 20, 4096, 1):
            try:
                while True:
                    fh.write(bytes(block))
            except OSError:
                pass
    return ballast


@pytest.mark.slow
def test_a_disk_filling_up_mid_run_ends_with_one_line_and_resume_finishes_bit_for_bit(reference, env, small_disk):
    disk = small_disk(16 << 20)  # room for the run, until another file takes it
    out = disk / "E.h5"
    proc = _spawn(env, out)
    _wait_until(out.with_suffix(".ckpt.h5").exists, proc)
    ballast = _fill(disk)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 1
    assert _one_line(err).startswith(f"mixerlab run: cannot write '{disk}/E.") and err.endswith(_kept(out))
    assert "': [Errno 28] No space left on device; kept: " in err
    assert sorted(p.name for p in disk.iterdir()) == ["E.ckpt.h5", "E.h5", "E.xdmf", "ballast"]
    ballast.unlink()  # there is room again
    resumed = _run(env, SMOKE, "--out", out, "--resume", *QUIET)
    assert resumed.returncode == 0, resumed.stderr
    assert_same_run(out, reference)
    assert_same_end_state(out, reference)


def test_a_bed_cache_that_cannot_be_written_is_a_warning_and_the_run_goes_on(reference, env, tmp_path):
    blocker = tmp_path / "not-a-folder"
    blocker.touch()
    out = tmp_path / "E.h5"
    done = _run(env, SMOKE, "--out", out, "--quiet", "--bed-cache", blocker / "beds")
    assert done.returncode == 0
    err = _one_line(done.stderr)
    assert err.startswith(f"mixerlab run: cannot write '{blocker}/beds/") and err.endswith(
        ".h5': [Errno 20] Not a directory; going on without caching the settled bed\n")
    assert_same_run(out, reference)


# ----- 2. --resume of a truncated run file --------------------------------------------------------
@pytest.fixture(scope="module")
def killed(tmp_path_factory, env) -> tuple[Path, int, list[int]]:
    """A smoke run SIGKILLed two frames past a checkpoint: (run file, frames up to the checkpoint, and
    for each frame the byte offset where its data ends)."""
    out = tmp_path_factory.mktemp("killed") / "K.h5"
    ckpt = out.with_suffix(".ckpt.h5")
    proc = _spawn(env, out)
    _wait_until(ckpt.exists, proc)
    _wait_until(lambda: _frames(out) >= load_checkpoint(ckpt)[1]["frames"] + 2, proc)
    proc.kill()
    proc.wait()
    frames, ends = load_checkpoint(ckpt)[1]["frames"], frame_ends(out)
    assert 3 <= frames < len(ends) and ends[frames] > ends[frames - 1]
    return out, frames, ends


@pytest.mark.slow
def test_resume_rebuilds_a_run_file_truncated_after_its_checkpoint_bit_for_bit(reference, env, killed, tmp_path):
    source, frames, ends = killed
    out = _copy_run(source, tmp_path)
    os.truncate(out, (ends[frames - 1] + out.stat().st_size) // 2)
    at = _checkpoint_time(out)
    done = _run(env, SMOKE, "--out", out, "--resume", *QUIET)
    assert done.returncode == 0
    assert _one_line(done.stderr).startswith(f"mixerlab run: '{out}' could not be reopened (")
    assert done.stderr.endswith(f"rebuilt it from its {frames} readable frames up to the checkpoint at "
                                f"{at}\n")
    assert_same_run(out, reference)
    assert_same_end_state(out, reference)


def test_resume_of_a_run_file_truncated_before_its_checkpoint_keeps_the_frames_that_can_be_read(reference, env, killed,
                                                                                                tmp_path):
    source, frames, ends = killed
    out = _copy_run(source, tmp_path)
    os.truncate(out, ends[frames - 3])  # frames - 2 and frames - 1 are cut off
    at = _checkpoint_time(out)
    done = _run(env, SMOKE, "--out", out, "--resume", *QUIET)
    assert done.returncode == 0
    assert _one_line(done.stderr).endswith(f"rebuilt it from its {frames - 2} readable frames up to the checkpoint "
                                           f"at {at}; 2 of the {frames} frames up to it could not be read and are "
                                           f"left out\n")
    got, want = read_run(out), read_run(reference)
    keep = [i for i in range(want.n_frames) if i not in (frames - 2, frames - 1)]
    np.testing.assert_array_equal(got.steps, want.steps[keep])
    assert got.positions.tobytes() == want.positions[keep].tobytes()
    assert_same_end_state(out, reference)


def test_resume_of_a_run_file_nothing_can_be_read_of_says_how_to_recover_and_changes_nothing(env, killed, tmp_path):
    source, _, _ = killed
    out = _copy_run(source, tmp_path)
    os.truncate(out, 100)
    at = _checkpoint_time(out)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    done = _run(env, SMOKE, "--out", out, "--resume", *QUIET)
    assert done.returncode == 2
    err = _one_line(done.stderr)
    assert err.startswith(f"mixerlab run: --resume: cannot read the run file '{out}' (")
    assert err.endswith(f"so its frames are lost, and the checkpoint (the state at {at}) cannot "
                        f"give them back; start the run again with --overwrite\n")
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


# ----- 3. checkpoint temporaries --------------------------------------------------------------------
THEIRS = [".E.ckpt.h5.k1ll3d_1.tmp", ".E.ckpt.h5.zz9_0abc.tmp", ".E.h5.r3bu1ld_.tmp"]
OTHERS = [".F.ckpt.h5.k1ll3d_1.tmp", ".E.h5.ckpt.h5.k1ll3d_1.tmp", "E.ckpt.h5.k1ll3d_1.tmp", ".E.ckpt.h5.tmp"]


@pytest.mark.slow
@pytest.mark.parametrize("how", ["--resume", "--overwrite"])
def test_resume_and_overwrite_remove_the_temporaries_of_their_run_only(reference, env, tmp_path, how):
    out = _copy_run(reference, tmp_path, "E.h5")
    for name in THEIRS + OTHERS:
        (tmp_path / name).write_bytes(b"half a checkpoint")
    done = _run(env, SMOKE, "--out", out, how, *QUIET)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["E.h5", "E.ckpt.h5", "E.xdmf", *OTHERS])
    assert_same_run(out, reference)
