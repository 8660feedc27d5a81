import os

import numpy as np
import pytest

from mixerlab.io import checkpoint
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
