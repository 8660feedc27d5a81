"""The protocol's stages and schedule, the bed measurement, the fill, and one real settle."""
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mixerlab.settings.config import Config, ConfigError
from mixerlab.model import fill as fill_module
from mixerlab.model.fill import fill_shell
from mixerlab.model.geometry import impeller_for
from mixerlab.io import read_run
from mixerlab.analysis.bed import floor_cover, measure_bed
from mixerlab.analysis.labels import colour_labels
from mixerlab.protocol import FILL, RECOLOUR, RUN, SETTLE, SPINUP, Protocol, Schedule
from mixerlab.model.scene import Scene
from mixerlab.engine.simulator import Simulator

PRESETS = Path(__file__).resolve().parent.parent / "presets"


def test_schedule_cuts_the_stages_into_steps():
    config = Config.from_dict({"impeller": {"rpm": 60.0}, "protocol": {"settle_s": 1.0, "spinup_revolutions": 2.0,
                                                                       "run_s": 3.0},
                               "output": {"frame_interval_s": 0.25, "checkpoint_interval_s": 0.4}})
    s = Schedule.from_config(config, dt=0.01)
    assert (s.settle_end, s.spinup_end, s.run_end) == (100, 300, 600)  # 2 rev at 60 rpm = 2 s
    assert (s.frame_every, s.checkpoint_every) == (25, 50)  # checkpoints on frames, about every 0.4 s
    assert [s.stage(k) for k in (0, 1, 100, 101, 299, 300, 301, 600)] == [
        FILL, SETTLE, SETTLE, SPINUP, SPINUP, RECOLOUR, RUN, RUN]
    assert s.next_event(0) == 25 and s.next_event(25) == 50 and s.next_event(99) == 100 and s.next_event(599) == 600
    assert s.is_frame(0) and s.is_frame(300) and not s.is_frame(301) and s.is_frame(600)
    assert not s.is_checkpoint(0) and s.is_checkpoint(50) and s.is_checkpoint(600) and not s.is_checkpoint(125)


def test_schedule_skips_the_spinup_when_the_impeller_does_not_turn():
    for impeller in ({"type": "none"}, {"rpm": 0.0}):
        s = Schedule.from_config(Config.from_dict({"impeller": impeller}), dt=0.01)
        assert s.spinup_end == s.settle_end == 100 and s.stage(100) == RECOLOUR


def test_schedule_ramps_the_impeller_up_and_lengthens_the_spinup_by_half_the_ramp():
    config = Config.from_dict({"impeller": {"rpm": 60.0}, "protocol": {"settle_s": 1.0, "spinup_revolutions": 2.0,
                                                                       "spinup_ramp_s": 0.5, "run_s": 3.0}})
    s = Schedule.from_config(config, dt=0.01)
    # 2 rev at 1 rev/s: the ramp turns 0.25 rev in 0.5 s, the rest takes 1.75 s -> 2.25 s of spin-up
    assert (s.settle_end, s.ramp_steps, s.spinup_end, s.run_end) == (100, 50, 325, 625)
    assert [s.speed_fraction(k) for k in (1, 100, 101, 125, 149, 150, 325, 625)] == [
        0.0, 0.0, 0.02, 0.5, 0.98, 1.0, 1.0, 1.0]


@pytest.mark.slow
def test_protocol_ramp_turns_the_impeller_the_requested_revolutions():
    """The smoke scene is ramped over a quarter of its spin-up; the impeller angle at recolouring
    is spinup_revolutions x 2 pi, to within the half step the discrete ramp adds (omega dt / 2)."""
    config = Config.from_toml(PRESETS / "smoke.toml", ["protocol.spinup_ramp_s=0.02", "protocol.settle_s=0.002"])
    sim = Simulator(Scene.from_config(config))
    protocol = Protocol(config, sim)
    sch = protocol.schedule
    protocol.begin()
    rpms = []
    while sim.steps < sch.spinup_end:
        step = protocol.advance(1)
        rpms.append((step, sim.control.rpm))
    ramp = [rpm for step, rpm in rpms if sch.settle_end < step <= sch.settle_end + sch.ramp_steps]
    assert len(ramp) == sch.ramp_steps > 10
    assert np.allclose(ramp, config.impeller.rpm * np.arange(1, sch.ramp_steps + 1) / sch.ramp_steps)
    omega = 2 * math.pi * config.impeller.rpm / 60.0
    assert sim.control.angle == pytest.approx(2 * math.pi * config.protocol.spinup_revolutions,
                                              abs=omega * sim.dt)


def _cubic_bed(layers: int, side: int, r: float):
    """Spheres of radius r on a simple cubic lattice side x side x layers from the floor."""
    a = 2 * r
    g = (np.arange(side) + 0.5) * a - side * a / 2
    gx, gy, gz = np.meshgrid(g, g, (np.arange(layers) + 0.5) * a, indexing="ij")
    return np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()]), side * a / math.sqrt(math.pi)


def test_measure_bed_on_a_cubic_lattice():
    r = 0.001
    x, radius_equal_area = _cubic_bed(layers=12, side=30, r=r)
    bed = measure_bed(x, np.full(len(x), r), radius_equal_area)  # cross-section = the lattice's square
    assert bed.solids_fraction == pytest.approx(math.pi / 6, rel=0.01)
    assert bed.depth_m == pytest.approx(12 * 2 * r, abs=0.5 * r)
    thrown = np.vstack([x, [[0, 0, 0.05], [0.01, 0, 0.06], [0, 0.01, 0.04]]])  # a few particles in flight
    again = measure_bed(thrown, np.full(len(thrown), r), radius_equal_area)
    assert again.depth_m == pytest.approx(bed.depth_m, abs=0.5 * r)


@pytest.mark.parametrize("lattice, cover", [("square", math.pi / 4), ("hexagonal", math.pi / (2 * math.sqrt(3)))])
def test_floor_cover_of_touching_monolayers(lattice, cover):
    """Touching spheres on the floor cover pi/4 (square) or pi/(2 sqrt 3) (hexagonal) of it; the
    layers above do not count. The core (r < R/2) is 60 diameters across, so counting the centres
    inside its circle misses or adds at most a one-diameter rim (0.65 % and 0.24 % here)."""
    r, R = 0.00075, 0.09
    n = int(R / r)
    i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
    if lattice == "square":
        xy = np.column_stack([i.ravel(), j.ravel()]) * 2 * r
    else:
        xy = np.column_stack([(i + 0.5 * (j % 2)).ravel(), j.ravel() * math.sqrt(3) / 2]) * 2 * r
    layers = [np.column_stack([xy, np.full(len(xy), (2 * k + 1) * r)]) for k in range(3)]
    x = np.vstack(layers)
    assert floor_cover(x, np.full(len(x), r), R) == pytest.approx(cover, rel=0.01)
    assert floor_cover(layers[0], np.full(len(xy), r), R) == pytest.approx(floor_cover(x, np.full(len(x), r), R))
    assert floor_cover(x, np.full(len(x), r), R, diameter=4 * r) == pytest.approx(2 * cover, rel=0.01)  # two layers


def test_colour_labels():
    x = np.array([[0.01, 0.001, 0.001], [-0.001, 0.01, 0.005], [-0.01, -0.001, 0.009], [0.001, -0.01, 0.019]])
    assert colour_labels("quadrants", x, 0.02, 0.02, 0.0).tolist() == [0, 1, 2, 3]
    assert colour_labels("quadrants", x, 0.02, 0.02, 4 * math.pi + 0.5 * math.pi).tolist() == [3, 0, 1, 2]
    assert colour_labels("annuli", x * [1, 1, 0] * 1.9, 0.02, 0.02, 0.0).tolist() == [3, 3, 3, 3]
    assert colour_labels("layers", x, 0.02, 0.02, 0.0).tolist() == [0, 1, 1, 3]


@pytest.mark.parametrize("fill", ["lattice", "random"])
@pytest.mark.parametrize("preset", ["classroom", "smoke"])
def test_fill_has_no_overlapping_pair_and_clears_the_walls(preset, fill):
    config = Config.from_toml(PRESETS / f"{preset}.toml", overrides=[f"particles.fill={fill}"])
    x, r = fill_shell(config, np.random.default_rng(config.seed), impeller_for(config))
    for lo in range(0, len(x), 500):  # brute force over all pairs
        d = np.linalg.norm(x[lo:lo + 500, None, :] - x[None, :, :], axis=2)
        gap = d - (r[lo:lo + 500, None] + r[None, :])
        gap[np.arange(len(gap)), lo + np.arange(len(gap))] = np.inf
        assert gap.min() > 0
    assert (x[:, 2] > r).all() and (np.hypot(x[:, 0], x[:, 1]) + r < config.shell.radius_m).all()
    blade = config.impeller
    tip = config.shell.radius_m - blade.blade_wall_clearance_m  # blade_span_m = 0 in both presets
    inside = ((np.abs(x[:, 1]) < 0.5 * blade.blade_thickness_m + r) & (np.abs(x[:, 0]) < tip + r)
              & (x[:, 2] < blade.blade_height_m + r))
    assert not inside.any()  # the blade lies along x at angle 0
    assert len(x) == fill_module.particle_count(config)


@pytest.mark.parametrize("fill", ["lattice", "random"])
def test_fill_clears_a_mesh_impeller(fill):
    """The mesh blade of the fast-meshblade preset: no sphere of either fill reaches the mesh
    (MeshImpeller.distance: to the triangles, 0 inside by the winding number), and the fill keeps its
    count."""
    config = Config.from_toml(PRESETS / "fast-meshblade-quadrants.toml", overrides=[f"particles.fill={fill}"])
    mesh = impeller_for(config)
    x, r = fill_shell(config, np.random.default_rng(1), mesh)
    assert (mesh.distance(x) > r).all() and len(x) == fill_module.particle_count(config)


def test_random_fill_is_uniform_in_its_column_and_has_no_lattice():
    """The random fill of the fast disc (5 946 spheres): equal volumes of the column hold equal counts
    (Poisson scatter, sqrt(n/4) = 39: 5 sigma allowed), and the floor layer has no lattice: its
    x coordinates, folded on the lattice pitch 1.1 d, spread over the pitch (a lattice puts them within
    the 0.05 d jitter of one value)."""
    config = Config.from_toml(PRESETS / "fast-disc-quadrants.toml", overrides=["particles.fill=random"])
    x, _ = fill_shell(config, np.random.default_rng(1), impeller_for(config))
    d, r_fit = config.particles.diameter_max_m, config.shell.radius_m - 0.55 * config.particles.diameter_max_m
    z_lo, z_hi = 0.55 * d, x[:, 2].max()
    inner = np.hypot(x[:, 0], x[:, 1]) < r_fit / math.sqrt(2)  # equal areas inside and outside
    lower = x[:, 2] < 0.5 * (z_lo + z_hi)
    for part in (inner & lower, inner & ~lower, ~inner & lower, ~inner & ~lower):
        assert abs(part.sum() - len(x) / 4) < 5 * math.sqrt(len(x) / 4)
    lattice = Config.from_toml(PRESETS / "fast-disc-quadrants.toml")
    for xs, spread in ((x, True), (fill_shell(lattice, np.random.default_rng(1), impeller_for(lattice))[0], False)):
        floor = xs[xs[:, 2] < xs[:, 2].min() + 0.5 * d]
        folded = np.mod(floor[:, 0], 1.1 * d) / (1.1 * d)
        assert (np.histogram(folded, bins=10, range=(0, 1))[0].min() > 0.05 * len(floor)) == spread


def test_random_fill_refuses_more_than_its_column_takes():
    """Random sequential insertion jams at a packing of 0.38: 800 spheres in the smoke shell (a packing of
    0.43 in spheres of the fill's least distance, counting their reach beyond the centres' column) are refused."""
    config = Config.from_toml(PRESETS / "smoke.toml", overrides=["particles.fill=random", "particles.count=800"])
    with pytest.raises(ConfigError, match="'particles.fill' = 'random': needs 800 particles but .* took only"):
        fill_shell(config, np.random.default_rng(1), impeller_for(config))


@pytest.mark.slow
@pytest.mark.parametrize("fill, settle_s", [("lattice", 0.15), ("random", 0.25)])
def test_settled_bed_reaches_the_target_depth(tmp_path, fill, settle_s):
    """SLOW (5-15 s on two shared cores): ~1800 spheres of 3 mm settle in a 60 mm shell, run through
    `mixerlab run` in a fresh process (a second Simulator in one process recompiles). The random fill
    pours from a column about three times the bed's depth, so it falls longer before it comes to rest."""
    preset = tmp_path / "settle.toml"
    preset.write_text(
        "[shell]\nradius_m = 0.030\nheight_m = 0.060\n"
        "[impeller]\nblade_height_m = 0.006\nblade_thickness_m = 0.003\n"
        "[particles]\ndiameter_min_m = 0.00285\ndiameter_max_m = 0.00315\nbed_depth_m = 0.015\n"
        f"fill = \"{fill}\"\n"
        f"[protocol]\nsettle_s = {settle_s}\nspinup_revolutions = 0.0\nrun_s = 0.0\n")
    out = tmp_path / "settle.h5"
    env = dict(os.environ, ENABLE_TAICHI_HEADER_PRINT="false")
    done = subprocess.run([sys.executable, "-m", "mixerlab.cli", "run", str(preset), "--out", str(out),
                           "--no-bed-cache"], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    run = read_run(out)
    settled = len(run.times) - 1  # the last frame: the run ends with the settle stage
    assert run.times[settled] == pytest.approx(settle_s, abs=1e-4)
    depth = run.observables["bed_depth_m"][settled]
    logged = re.search(r"settled bed: depth ([0-9.]+) mm \(target 15\.00 mm\)", done.stderr)
    assert logged and float(logged.group(1)) == pytest.approx(1e3 * depth, abs=0.006)  # the log rounds to 0.01 mm
    assert abs(depth - 0.015) < 0.003  # within one diameter
    assert 0.5 < run.observables["solids_fraction"][settled] < 0.64
    assert run.observables["kinetic_energy_J"][settled] < 1e-5  # at rest: ~1e-3 of the fill's potential energy drop
    frame = run.frame(settled)
    bed = measure_bed(frame.x, frame.radius, 0.030)  # radii stored as float32 in the run file
    assert bed.depth_m == pytest.approx(depth, rel=1e-6)
    assert bed.solids_fraction == pytest.approx(run.observables["solids_fraction"][settled], rel=1e-6)
