"""Memory and disk budgets: estimated before anything is allocated, and checked against what is allocated."""
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import taichi as ti

from mixerlab import Simulator
from mixerlab.model.budget import cell_count, check_disk, check_memory, field_bytes_per_particle, memory_bytes
from mixerlab.settings.config import Config, ConfigError
from mixerlab.model.scene import Scene

SMOKE = Path(__file__).resolve().parent.parent / "presets" / "smoke.toml"


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_field_estimate_matches_the_allocated_fields(precision):
    """The estimate is within 5 % of the bytes of every field the simulator made (per particle, and
    the cell list's per-cell arrays)."""
    config = Config.from_toml(SMOKE, [f"numerics.precision={precision}"])
    sim = Simulator(config)
    fields = [v for part in (sim.model, sim.state) for v in vars(part).values() if isinstance(v, ti.Field)]
    allocated = sum(f.to_numpy().nbytes for f in fields)
    s = sim.state
    estimate = sim.scene.n * field_bytes_per_particle(s.nbr.shape[2], s.xi_wall.shape[1],
                                                      8 if precision == "float64" else 4, sim.friction)
    estimate += 12 * cell_count(config)
    assert len(fields) > 25
    assert estimate == pytest.approx(allocated, rel=0.05)


def test_a_scene_larger_than_the_memory_is_refused_in_one_line():
    config = Config.from_toml(SMOKE, ["particles.count=2000000"])
    need = sum(memory_bytes(config, 2_000_000).values())
    assert 2e9 < need < 2e10  # a few kB a particle
    with pytest.raises(ConfigError, match=r"^scene: 2000000 particles need about .* GB of memory .* but this machine "
                                          r"has 1 GB available; lower particles.count$"):
        check_memory(config, 2_000_000, available=10**9)
    check_memory(config, 2_000_000, available=10 * need)


def test_the_cli_refuses_300_million_particles_before_allocating(tmp_path):
    """The case from the issue: no fill is attempted (the child stays small and quick), exit 2, one line."""
    out = tmp_path / "big.h5"
    child = subprocess.run([sys.executable, "-m", "mixerlab.cli", "run", str(SMOKE), "--out", str(out),
                            "--set", "particles.count=300000000"], capture_output=True, text=True, timeout=120)
    assert child.returncode == 2
    err = child.stderr.strip().splitlines()
    assert len(err) == 1 and "300000000 particles need about" in err[0] and "lower particles.count" in err[0]
    assert resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss < 2_000_000  # [kB]: < 2 GB, no 11.8 GB fill
    assert not out.exists()


def test_a_count_the_shell_cannot_hold_blames_the_count():
    with pytest.raises(ConfigError, match=r"^'particles.count' = 100000: needs 100000 particles but the shell holds only"):
        Scene.from_config(Config.from_toml(SMOKE, ["particles.count=100000"]))


def test_a_run_file_larger_than_the_disk_is_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"needs about .* free; raise output.frame_interval_s"):
        check_disk(tmp_path / "run.h5", 10**6, 10**9)
    check_disk(tmp_path / "sub" / "run.h5", 100, 10)  # a folder still to be made is judged by its parent's disk
    assert np.isfinite(sum(memory_bytes(Config.from_toml(SMOKE), 400).values()))
