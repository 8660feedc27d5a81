"""A mesh impeller in the whole engine: the blade as a mesh and as analytic plates push single spheres
alike at faces, edges and corners (forces, the particle's torque, the impeller's torque and power),
a bed stirred by each follows the same path over a short stretch, the mesh contacts survive
re-sorting and save/load bit for bit, the preset runs end to end with its torque in the run file,
and the sweep machinery runs a mesh blade's jobs.

Tolerances: single spheres are float64, so the mesh's closest points (other arithmetic than the
box's clamp) agree to ~1e-15 m and the forces to 1e-9 relative. A stirred bed is float32 and
chaotic: over 300 steps the two paths stay within 1e-6 m (a few float32 ulps of 0.05 m grown by
the contacts), far below the 0.1 mm a mixing measure could see.
"""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mixerlab import Blade, Scene, Shell, Simulator
from mixerlab.io import read_run
from mixerlab.model.geometry import MeshImpeller
from mixerlab.model.mesh import ImpellerMesh
from mixerlab.settings.config import Config

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)

R = 0.00075
ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, ENABLE_TAICHI_HEADER_PRINT="false")
BLADE = Blade(arms=4, tip_radius=0.03, height=0.012, thickness=0.004, floor_clearance=0.001)


def as_mesh(blade: Blade) -> MeshImpeller:
    return MeshImpeller(ImpellerMesh.from_trimesh(blade.mesh()), "Blade.mesh")


def probes(angle: float) -> np.ndarray:
    """Sphere centres touching the 4-arm blade turned to `angle`: on faces, edges, corners, the top,
    the concave corner at the axis, and one clear of it, each overlapping by 0.1 R."""
    lo, hi = BLADE.box
    r_in = R * 0.9  # centre distance from the surface: overlap 0.1 R (5 % of d, under the guard)
    local = [[0.015, hi[1] + r_in, 0.006], [0.015, lo[1] - r_in, 0.006], [hi[0] + r_in, 0.0, 0.006],
             [0.015, 0.0, hi[2] + r_in], [0.02, 0.0, lo[2] - r_in],
             [hi[0] + r_in / math.sqrt(2), hi[1] + r_in / math.sqrt(2), 0.006],
             [hi[0] + r_in / math.sqrt(3), hi[1] + r_in / math.sqrt(3), hi[2] + r_in / math.sqrt(3)],
             [0.015, hi[1] + r_in / math.sqrt(2), hi[2] + r_in / math.sqrt(2)],
             [hi[1] + r_in, hi[1] + r_in, 0.006],  # the inside corner of two plates at the axis: two contacts
             [0.015, 0.01, 0.006]]
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[x * c - y * s, x * s + y * c, z] for x, y, z in local])


@pytest.mark.parametrize("angle", [0.0, 0.4, 2.2])
def test_the_blade_as_a_mesh_pushes_single_spheres_as_the_analytic_plates(angle):
    """Every probe, moving and spinning, against the turning blade: one step's force and torque on it
    and the impeller's torque and power agree between the mesh and the plates (float64)."""
    x = probes(angle)
    rng = np.random.default_rng(3)
    v, w = rng.normal(0, 0.05, x.shape), rng.normal(0, 20.0, x.shape)
    results = []
    for impeller in (BLADE, as_mesh(BLADE)):
        scene = Scene.from_arrays(probes(0.0), velocities=v, angular_velocities=w, radii=R, gravity=(0, 0, 0),
                                  floor=False, impeller=impeller, rpm=120.0, shell=Shell(0.04, 0.03))
        sim = Simulator(scene, precision="float64")
        arrays, meta = sim.save_state()  # the probes and the blade turned to `angle` together
        arrays["x"] = x[arrays["ids"]]
        sim.load_state(arrays, dict(meta, angle=angle))
        sim.step(1)
        results.append((*sim.forces(), *sim.take_impeller_means()))
    (f_a, t_a, torque_a, power_a), (f_m, t_m, torque_m, power_m) = results
    scale = float(np.abs(f_a).max())
    assert scale > 0.01  # the probes touch: ~k 0.1 R = 0.075 N
    assert np.all(np.abs(f_a).sum(axis=1)[:-1] > 0) and not np.any(f_a[-1])  # every probe but the last touches
    np.testing.assert_allclose(f_m, f_a, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(t_m, t_a, rtol=0, atol=1e-9 * scale * R)
    assert torque_m == pytest.approx(torque_a, rel=1e-9, abs=1e-15)
    assert power_m == pytest.approx(power_a, rel=1e-9, abs=1e-15)


def _stirred(impeller, steps: int, save_at: int | None = None):
    config = Config.from_toml(ROOT / "presets" / "smoke.toml")
    scene = Scene.from_config(config).replace(impeller=impeller, rpm=200.0, reorder_every=2)
    sim = Simulator(scene)
    if save_at is not None:
        sim.step(save_at)
        arrays, meta = sim.save_state()
        sim.close()  # its fields (and compiled kernels) go to the next Simulator (engine/pool.py)
        sim = Simulator(scene)
        sim.load_state(arrays, meta)
        sim.step(steps - save_at)
    else:
        sim.step(steps)
    return sim


def test_a_bed_stirred_by_the_mesh_blade_follows_the_analytic_blade():
    """The smoke bed (its own blade, turning at 200 rpm, re-sorted every 2 rebuilds) over 300 steps:
    positions within 1e-6 m of the analytic blade's, with many mesh contacts on the way; the mean
    impeller torque and power over the 300 steps agree to 1e-5 relative (the float32 forces differ by
    the ulps of the closest points' arithmetic, 6e-8 relative each; measured 7e-7)."""
    config = Config.from_toml(ROOT / "presets" / "smoke.toml")
    blade = Scene.from_config(config).impeller
    analytic, mesh = _stirred(blade, 300), _stirred(as_mesh(blade), 300)
    assert np.abs(mesh.frame().x - analytic.frame().x).max() < 1e-6
    (torque_a, power_a), (torque_m, power_m) = analytic.take_impeller_means(), mesh.take_impeller_means()
    assert torque_a > 0 and torque_m == pytest.approx(torque_a, rel=1e-5)
    assert power_m == pytest.approx(power_a, rel=1e-5)
    assert mesh.diagnostics()["mesh_contacts_dropped"] == 0
    assert mesh.diagnostics()["rebuilds"] > 4  # the mesh slots were carried through re-sorting


def test_mesh_contacts_survive_save_and_load_bit_for_bit():
    """Saved mid-stir and loaded into a fresh simulator, a mesh-stirred bed goes on exactly as one
    that never stopped (the mesh slots' springs and points are part of the state)."""
    config = Config.from_toml(ROOT / "presets" / "smoke.toml")
    blade = as_mesh(Scene.from_config(config).impeller)
    straight = _stirred(blade, 240)
    x, v = straight.frame().x, straight.frame().v
    straight.close()
    resumed = _stirred(blade, 240, save_at=130)
    assert np.array_equal(x, resumed.frame().x)
    assert np.array_equal(v, resumed.frame().v)


def test_the_pitched_preset_runs_and_records_its_torque(tmp_path):
    """`mixerlab run` of the shipped pitched-impeller preset, shortened: a complete run file whose
    run stage has a positive mean torque (the bed resists the turning impeller) and power = torque x spin."""
    out = tmp_path / "pitched.h5"
    sets = ["particles.bed_depth_m=0.010", "protocol.settle_s=0.1", "protocol.spinup_revolutions=0.25",
            "protocol.run_s=0.1", "output.frame_interval_s=0.02"]
    done = subprocess.run([sys.executable, "-m", "mixerlab.cli", "run", "fast-pitched-quadrants", "--out", str(out),
                           "--quiet", "--no-bed-cache", *[a for s in sets for a in ("--set", s)]],
                          capture_output=True, text=True, env=ENV, timeout=900)
    assert done.returncode == 0, done.stderr
    run = read_run(out)
    torque, power = run.observables["impeller_torque_Nm"], run.observables["impeller_power_W"]
    spinning = run.observables["stage"] >= 3  # after the recolour: full speed
    omega = 100.0 * 2 * math.pi / 60
    assert torque[spinning].mean() > 0
    np.testing.assert_allclose(power[spinning], torque[spinning] * omega, rtol=1e-6)


@pytest.mark.parametrize("setting, message", [
    ("impeller.mesh_path=nowhere.stl", "impeller.mesh_path = 'nowhere.stl': no such file"),
    ("impeller.mesh_offset_x_m=0.03", "the mesh reaches outside the shell"),
    ("impeller.mesh_scale=-1", "'impeller.mesh_scale' = -1.0: must be a finite number > 0"),
])
def test_a_bad_mesh_setting_is_one_line_and_exit_2(tmp_path, setting, message):
    out = tmp_path / "x.h5"
    done = subprocess.run([sys.executable, "-m", "mixerlab.cli", "run", "fast-pitched-quadrants", "--out", str(out),
                           "--set", setting], capture_output=True, text=True, env=ENV, timeout=120)
    assert done.returncode == 2 and message in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and not out.exists()


def test_the_sweep_runs_the_mesh_blade_as_an_ordinary_job(tmp_path):
    """The smoke mixer's blade as a mesh beside the analytic plates, one seed each, through `mixerlab
    sweep` on a local cluster: both jobs run to the end with the measures of `mixerlab analyze`, and in
    both the bed resists the turning blade. No statistical claim: the fills differ (the mesh is kept
    clear in 3-D, the plates as columns), so two seeds could not decide one; the blades agree on
    identical states (the tests above), and presets/sweeps/mesh-blade.toml compares them with 4 seeds."""
    config = Config.from_toml(ROOT / "presets" / "smoke.toml")
    blade = Scene.from_config(config).impeller
    stl = tmp_path / "smoke-blade.stl"
    blade.mesh().export(stl)
    sweep_file = tmp_path / "smoke-mesh.toml"
    sweep_file.write_text(f'base = "smoke"\nseeds = 1\nreference = {{ "impeller.type" = "blade" }}\n'
                          f'[set]\n"impeller.mesh_path" = "{stl}"\n[axes]\n"impeller.type" = ["blade", "mesh"]\n')
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "mixerlab.cli", "sweep", str(sweep_file), "--workers", "2",
                           "--out", str(out)], capture_output=True, text=True, env=ENV, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "2 jobs (2 run now, 0 finished before): 2 ok" in done.stdout
    results = {r["impeller.type"]: r for r in json.loads((out / "results.json").read_text())}
    for kind in ("blade", "mesh"):
        run = read_run(out / results[kind]["run"])
        assert run.parameters["impeller"]["type"] == kind
        assert isinstance(results[kind]["percent_mixed_at_13_rev.quadrants"], float)
        assert results[kind]["mean_torque_run_Nm"] > 0  # the bed resists the blade at +rpm


def test_another_mesh_file_at_the_same_path_is_another_run_and_another_bed(tmp_path, monkeypatch):
    """The run and bed-cache fingerprints follow the mesh file's content, not only its path."""
    from mixerlab.io.bedcache import bed_fingerprint
    from mixerlab.io.provenance import run_fingerprint

    stl = tmp_path / "m.stl"
    Blade(2, 0.03, 0.01, 0.004, 0.0).mesh().export(stl)
    config = Config.from_toml(ROOT / "presets" / "fast-pitched-quadrants.toml", [f"impeller.mesh_path={stl}",
                                                                                   "impeller.mesh_scale=1.0"])
    before = run_fingerprint(config), bed_fingerprint(config)
    Blade(2, 0.03, 0.012, 0.004, 0.0).mesh().export(stl)  # a taller blade, same path
    after = run_fingerprint(config), bed_fingerprint(config)
    assert before[0] != after[0] and before[1] != after[1]
