"""The settled-bed cache: what its fingerprint depends on, its files, and a reused bed continuing bit for bit."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mixerlab.io import bedcache
from mixerlab.settings.config import Config
from mixerlab.io import load_checkpoint, read_run
from mixerlab.protocol import OBSERVABLES, SETTLE

SMOKE = Path(__file__).resolve().parent.parent / "presets" / "smoke.toml"


def _fingerprint(*overrides: str) -> str:
    return bedcache.bed_fingerprint(Config.from_toml(SMOKE, overrides))


@pytest.mark.parametrize("override", ["impeller.rpm=60", "impeller.direction=-1", "protocol.colouring=annuli",
                                      "protocol.run_s=3", "protocol.spinup_revolutions=1", "output.path='x.h5'",
                                      "output.frame_interval_s=0.02", "numerics.threads=1", "name='other'"])
def test_fingerprint_ignores_what_does_not_shape_the_settled_bed(override):
    assert _fingerprint(override) == _fingerprint()


@pytest.mark.parametrize("override", ["seed=2", "particles.diameter_min_m=0.0029", "particles.bed_depth_m=0.007",
                                      "shell.radius_m=0.021", "impeller.blade_height_m=0.005", "impeller.type=disc",
                                      "material.particle_wall.friction=0.3", "numerics.dt_fraction=0.04",
                                      "numerics.precision=float64", "numerics.skin_m=0.0004", "gravity_m_s2=9.8",
                                      "protocol.settle_s=0.06"])
def test_fingerprint_follows_the_fill_and_the_physics(override):
    assert _fingerprint(override) != _fingerprint()


class _Stub:
    """Stands in for a Simulator: save_state/load_state only."""

    def __init__(self, arrays=None, meta=None):
        self.arrays, self.meta = arrays, meta

    def save_state(self):
        return self.arrays, self.meta

    def load_state(self, arrays, meta):
        self.arrays, self.meta = arrays, meta


def test_save_then_load_round_trips_and_foreign_or_broken_files_are_misses(tmp_path):
    config = Config.from_toml(SMOKE)
    arrays = {"x": np.arange(12, dtype=np.float32).reshape(4, 3), "ids": np.arange(4)}
    meta = {"t": 0.05, "steps": 2654, "n": 4}
    assert bedcache.load_bed(tmp_path, config) is None
    path = bedcache.save_bed(tmp_path, config, _Stub(arrays, meta), {"bed_depth_m": 0.01})
    assert path == tmp_path / f"{bedcache.bed_fingerprint(config)}.h5"
    bed = bedcache.load_bed(tmp_path, config)
    assert bed.state == meta and bed.observables == {"bed_depth_m": 0.01}
    target = _Stub()
    bed.restore(target)
    assert target.meta == meta and target.arrays["x"].tobytes() == arrays["x"].tobytes()
    other = Config.from_toml(SMOKE, ["seed=2"])
    path.rename(bedcache.bed_path(tmp_path, other))  # a file whose content is another config's bed
    assert bedcache.load_bed(tmp_path, other) is None
    bedcache.bed_path(tmp_path, config).write_bytes(b"not HDF5")
    assert bedcache.load_bed(tmp_path, config) is None


def _run(out: Path, cache: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, ENABLE_TAICHI_HEADER_PRINT="false")
    return subprocess.run([sys.executable, "-m", "mixerlab.cli", "run", str(SMOKE), "--out", str(out), "--quiet",
                           "--bed-cache", str(cache)], env=env, capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_a_cached_bed_is_reused_and_the_run_continues_bit_for_bit(tmp_path):
    cache = tmp_path / "beds"
    miss, hit = tmp_path / "miss.h5", tmp_path / "hit.h5"
    assert _run(miss, cache).returncode == 0
    cached = bedcache.bed_path(cache, Config.from_toml(SMOKE))
    assert [p.name for p in cache.iterdir()] == [cached.name]
    assert _run(hit, cache).returncode == 0
    a, b = read_run(miss), read_run(hit)
    assert (a.provenance["bed_cache"], b.provenance["bed_cache"]) == ("miss", "hit")
    settle_end = int(a.steps[np.nonzero(a.observables["stage"] == SETTLE)[0][-1]])
    _, meta = load_checkpoint(cached)
    assert meta["state"]["steps"] == settle_end
    keep = (a.steps == 0) | (a.steps >= settle_end)  # the reused run has no frames inside the settle stage
    np.testing.assert_array_equal(b.steps, a.steps[keep])
    for name in OBSERVABLES:
        np.testing.assert_array_equal(b.observables[name], a.observables[name][keep])
    for name in ("positions", "velocities", "angular_velocities", "labels"):
        assert getattr(b, name).tobytes() == getattr(a, name)[keep].tobytes(), name
    end_a, _ = load_checkpoint(miss.with_suffix(".ckpt.h5"))
    end_b, _ = load_checkpoint(hit.with_suffix(".ckpt.h5"))
    assert all(end_a[k].tobytes() == end_b[k].tobytes() for k in end_a)
