import errno
import os
import resource

import numpy as np
import pytest

from mixerlab.io import checkpoint
from mixerlab.io.atomic import temporaries
from mixerlab.io.checkpoint import load_checkpoint, save_checkpoint

RNG = np.random.default_rng(3)
ARRAYS = {"x": RNG.random((5, 3)).astype(np.float32), "v": RNG.random((5, 3)),
          "labels": np.array([-1, 0, 1, 2, 1], dtype=np.int32), "ids": np.arange(5, dtype=np.int64),
          "contacts": np.zeros((0, 2), dtype=np.int64), "flags": np.array([True, False]), "angle": np.float64(1.25)}
META = {"step": 1200, "time": 0.012, "impeller_angle": 0.75, "fingerprint": "sha256:abc",
        "rng": np.random.default_rng(5).bit_generator.state}


def test_round_trip_exact(tmp_path):
    path = tmp_path / "ckpt.h5"
    save_checkpoint(path, ARRAYS, META)
    arrays, meta = load_checkpoint(path)
    assert meta == META
    assert arrays.keys() == ARRAYS.keys()
    for name, want in ARRAYS.items():
        got = arrays[name]
        want = np.asarray(want)
        assert isinstance(got, np.ndarray) and got.dtype == want.dtype and got.shape == want.shape
        assert got.tobytes() == want.tobytes()
    assert os.listdir(tmp_path) == ["ckpt.h5"]


def test_crash_before_rename_keeps_previous(tmp_path, monkeypatch):
    path = tmp_path / "ckpt.h5"
    save_checkpoint(path, ARRAYS, META)

    def crash(src, dst):
        raise OSError("simulated crash")

    monkeypatch.setattr(checkpoint.os, "replace", crash)
    with pytest.raises(OSError, match="simulated crash"):
        save_checkpoint(path, {"x": np.ones(3)}, {"step": 9999})
    arrays, meta = load_checkpoint(path)
    assert meta == META and arrays["x"].tobytes() == ARRAYS["x"].tobytes()
    assert os.listdir(tmp_path) == ["ckpt.h5"]


def test_rejects_foreign_files(tmp_path):
    import h5py
    text, other = tmp_path / "a.txt", tmp_path / "b.h5"
    text.write_text("not a checkpoint")
    with h5py.File(other, "w") as f:
        f["x"] = 1
    for path in (text, other):
        with pytest.raises(ValueError, match="is not a MixerLab checkpoint") as err:
            load_checkpoint(path)
        assert "\n" not in str(err.value)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.h5")
    with pytest.raises(TypeError):
        save_checkpoint(tmp_path / "c.h5", {}, {"bad": object()})
    assert not (tmp_path / "c.h5").exists()


def test_a_failed_write_keeps_the_previous_checkpoint_and_leaves_no_temporary(tmp_path):
    """A file-size limit (EFBIG; a full disk is alike) is a plain OSError, and HDF5 is left unharmed."""
    path = tmp_path / "ckpt.h5"
    save_checkpoint(path, ARRAYS, META)
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (2 * path.stat().st_size, hard))  # SIGXFSZ: Python ignores it
    try:
        with pytest.raises(OSError) as err:
            save_checkpoint(path, {"x": np.zeros(10**6)}, {"step": 9999})
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert err.value.errno == errno.EFBIG
    arrays, meta = load_checkpoint(path)
    assert meta == META and arrays["x"].tobytes() == ARRAYS["x"].tobytes()
    assert os.listdir(tmp_path) == ["ckpt.h5"]


def test_temporaries_are_those_of_the_file_only(tmp_path):
    path = tmp_path / "run.ckpt.h5"
    theirs = [".run.ckpt.h5.a1b2_c3d.tmp", ".run.ckpt.h5.zzzzzzzz.tmp"]
    others = [".run.ckpt.h5.tmp", ".run.ckpt.h5.x.y.tmp", "run.ckpt.h5.a1b2_c3d.tmp", ".run.ckpt.h5.a1b2_c3d",
              ".other.ckpt.h5.a1b2_c3d.tmp", ".run.ckpt.h5.ckpt.h5.a1b2_c3d.tmp"]
    for name in theirs + others:
        (tmp_path / name).touch()
    assert temporaries(path) == [tmp_path / name for name in sorted(theirs)]
    assert temporaries(tmp_path / "missing" / "run.ckpt.h5") == []
