"""Memory and disk budgets: estimated before anything is allocated, and checked against what is allocated."""
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import taichi as ti

from mixerlab import Simulator
from mixerlab.io import RunWriter
from mixerlab.model.budget import (CELLS_LEAST, capacity, cell_count, check_disk, check_memory, field_bytes_per_particle, memory_bytes,
                                   run_file_bytes)
from mixerlab.model.frame import Frame
from mixerlab.settings.config import Config, ConfigError
from mixerlab.model.scene import Scene

SMOKE = Path(__file__).resolve().parent.parent / "presets" / "smoke.toml"


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_field_estimate_matches_the_allocated_fields(precision):
    """The estimate is within 5 % of the bytes of every field the simulator made (per particle, and
    the cell list's per-cell arrays)."""
    config = Config.from_toml(SMOKE, [f"numerics.precision={precision}"])
    sim = Simulator(config)
    fields = [v for part in (sim.model, sim.state) for v in vars(part).values() if isinstance(v, ti.Field)]
    allocated = sum(f.to_numpy().nbytes for f in fields)
    s = sim.state
    estimate = capacity(sim.scene.n) * field_bytes_per_particle(s.nbr.shape[2], s.xi_wall.shape[1],
                                                                8 if precision == "float64" else 4, sim.friction)
    estimate += 12 * capacity(cell_count(config), CELLS_LEAST)  # the fields' room (fields.py), not only the rows in use
    assert estimate == pytest.approx(allocated, rel=0.05)
    # and what check_memory is told, from the config alone (its own slot counts), is the same
    assert memory_bytes(config, sim.scene.n)["fields"] == pytest.approx(allocated, rel=0.05)


def test_a_scene_larger_than_the_memory_is_refused_in_one_line():
    config = Config.from_toml(SMOKE, ["particles.count=2000000"])
    need = sum(memory_bytes(config, 2_000_000).values())
    with pytest.raises(ConfigError, match=rf"^scene: 2000000 particles need about {need / 1e9:.3g} GB of memory "
                                          r".* but this machine has 1 GB available; lower particles.count$"):
        check_memory(config, 2_000_000, available=10**9)
    check_memory(config, 2_000_000, available=math.ceil(need / 0.9) + 1)  # up to 90 % of what is free: taken
    with pytest.raises(ConfigError, match="2000000 particles need about"):
        check_memory(config, 2_000_000, available=math.floor(need / 0.9) - 1)


def test_the_cli_refuses_300_million_particles_before_allocating(tmp_path):
    """The case from the issue: no fill is attempted (the child stays small and quick), exit 2, one line."""
    out = tmp_path / "big.h5"
    with (tmp_path / "stderr").open("w+") as stderr:
        child = subprocess.Popen([sys.executable, "-m", "mixerlab.cli", "run", str(SMOKE), "--out", str(out),
                                  "--set", "particles.count=300000000"], stdout=subprocess.DEVNULL, stderr=stderr)
        _, status, usage = os.wait4(child.pid, 0)  # this child's own resource usage, not earlier children's
        child.returncode = os.waitstatus_to_exitcode(status)
        stderr.seek(0)
        err = stderr.read().strip().splitlines()
    assert child.returncode == 2
    assert len(err) == 1 and "300000000 particles need about" in err[0] and "lower particles.count" in err[0]
    # [kB]: Python, numpy, h5py and Taichi's runtime take about 0.3 GB; the fill would take 11.8 GB
    assert usage.ru_maxrss < 2_000_000
    assert not out.exists()


def test_a_count_the_shell_cannot_hold_blames_the_count():
    with pytest.raises(ConfigError, match=r"^'particles.count' = 100000: needs 100000 particles but the shell holds only"):
        Scene.from_config(Config.from_toml(SMOKE, ["particles.count=100000"]))


def test_a_run_file_larger_than_the_disk_is_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"needs about .* free; raise output.frame_interval_s"):
        check_disk(tmp_path / "run.h5", 10**6, 10**9)
    check_disk(tmp_path / "sub" / "run.h5", 100, 10)  # a folder still to be made is judged by its parent's disk


def test_the_run_file_estimate_bounds_a_written_run_file(tmp_path):
    """20 000 particles, 10 frames: the file holds the frames' 40 bytes a particle (x, v, omega float32, a
    label int32; 8.0 MB) and some metadata, under the estimate's 64 bytes a particle and 1 MB more."""
    n, frames = 20_000, 10
    radius = np.full(n, 0.0015)
    x = np.random.default_rng(0).uniform(-0.02, 0.02, (n, 3)).astype(np.float32)
    with RunWriter(tmp_path / "run.h5", radius=radius, parameters=Config().to_dict(),
                   provenance={"version": "test"}) as w:
        for k in range(frames):
            w.write_frame(Frame(t=0.01 * k, step=k, x=x, v=x, omega=x, radius=radius, labels=np.zeros(n, np.int32),
                                impeller_angle=0.0, rpm=100.0))
    size = (tmp_path / "run.h5").stat().st_size  # measured 8.21 MB
    assert 40 * n * frames < size <= run_file_bytes(n, frames)


def test_a_run_file_just_larger_than_the_free_disk_is_refused(tmp_path, monkeypatch):
    """The run file's estimate against the folder's free bytes: equal is taken, one byte short refused."""
    need = run_file_bytes(5000, 300)
    free = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda _: free._replace(free=need))
    check_disk(tmp_path / "run.h5", 5000, 300)
    monkeypatch.setattr(shutil, "disk_usage", lambda _: free._replace(free=need - 1))
    with pytest.raises(ConfigError, match=rf"needs about {need / 1e9:.3g} GB \(300 frames of 5000 particles\)"):
        check_disk(tmp_path / "run.h5", 5000, 300)
