"""The throughput scene of benchmarks/throughput.py as a LIGGGHTS 3.8 case.

Writes into a work directory:
  data.mixer   the settled MixerLab bed (read_data, atom_style granular: id type diameter density x y z,
               plus a Velocities section with v and omega of the cached state);
  blade.stl    the 2-arm blade, one plate through the axis (trimesh box, z from floor_clearance up);
  in.mixer     the input deck: hooke/stiffness + tangential history with absolute damping, the floor
               and the shell as primitive walls, the blade as a mesh wall turning at the scene's rpm,
               then `run WARMUP` and REPEATS timed `run STEPS`.

The contact coefficients are mapped from MixerLab's Material (see README.md): LIGGGHTS's
`absolute_damping on` takes the damping coefficient c [N s/m] itself, while MixerLab computes
c = 2 zeta sqrt(m_eff k) per contact; the deck uses the mean-mass value per type pair
(particle-particle m_eff = m_mean / 2, particle-wall m_eff = m_mean, as MixerLab's walls use m).

    python benchmarks/peers/liggghts_deck.py [WORKDIR] [--steps 2000] [--warmup 200] [--repeats 1]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(HERE.parent))  # benchmarks/ (throughput.py)

import throughput  # noqa: E402
from mixerlab.model.scene import Blade, Material, Scene  # noqa: E402

DEFAULT_WORKDIR = ROOT / ".cache" / "peers" / "liggghts"
PARTICLES = 35000
SETTLE_S = 0.4  # what benchmarks/throughput.py settles for (its --settle-s default)


def bench_state(particles: int = PARTICLES, settle_s: float = SETTLE_S, threads: int = 2):
    """The benchmark scene and its cached settled state (settled once if the cache is missing)."""
    scene = throughput.bench_scene(particles)
    return scene, throughput.settled_state(scene, settle_s, threads)


def damping(material: Material, m_eff: float) -> tuple[float, float]:
    """MixerLab's (c_n, c_t) [N s/m] for a contact of effective mass m_eff [kg] (kernels/law.py):
    c_n = 2 zeta_n sqrt(m_eff k_n), c_t = 2 zeta_t sqrt(m_eff k_t), zeta_t = damping_t_ratio zeta_n."""
    k_t = material.k_n * material.k_t_ratio
    zeta_t = material.zeta * material.damping_t_ratio
    return 2.0 * material.zeta * math.sqrt(m_eff * material.k_n), 2.0 * zeta_t * math.sqrt(m_eff * k_t)


def contact_table(scene: Scene) -> dict:
    """Per type pair (1 particles, 2 walls) coefficients for the deck, and the spread the mean-mass
    choice hides. Type pair 2-2 (wall-wall) never occurs; it gets the particle-wall values."""
    m = scene.mass
    m_mean = float(m.mean())
    pp, pw = scene.particle_particle, scene.particle_wall
    cn_pp, ct_pp = damping(pp, 0.5 * m_mean)
    cn_pw, ct_pw = damping(pw, m_mean)
    m_lo, m_hi = float(m.min()), float(m.max())
    return {
        "m_mean_kg": m_mean, "m_min_kg": m_lo, "m_max_kg": m_hi,
        "zeta_pp": pp.zeta, "zeta_pw": pw.zeta,
        "kn": [[pp.k_n, pw.k_n], [pw.k_n, pw.k_n]],
        "kt": [[pp.k_n * pp.k_t_ratio, pw.k_n * pw.k_t_ratio], [pw.k_n * pw.k_t_ratio, pw.k_n * pw.k_t_ratio]],
        "gamman_abs": [[cn_pp, cn_pw], [cn_pw, cn_pw]],
        "gammat_abs": [[ct_pp, ct_pw], [ct_pw, ct_pw]],
        "coefficientFriction": [[pp.friction, pw.friction], [pw.friction, pw.friction]],
        # MixerLab's c_n over the real extremes of the size range (the deck uses one value per type pair)
        "cn_pp_range": [damping(pp, 0.5 * m_lo)[0], damping(pp, 0.5 * m_hi)[0]],
        "cn_pw_range": [damping(pw, m_lo)[0], damping(pw, m_hi)[0]],
    }


def box(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Simulation box [m]: MixerLab's neighbour-grid domain (shell + r_max sideways, -r_max..H in z)."""
    return scene.domain()


def write_data(path: Path, scene: Scene, state: tuple[dict, dict]) -> int:
    """LIGGGHTS data file of the settled bed in MixerLab's internal order (atom id = slot + 1)."""
    arrays, _ = state
    ids = np.asarray(arrays["ids"])
    x = np.asarray(arrays["x"], np.float64)
    v = np.asarray(arrays["v"], np.float64)
    w = np.asarray(arrays["omega"], np.float64)
    d = 2.0 * scene.radius[ids]
    rho = scene.density[ids]
    lo, hi = box(scene)
    n = len(ids)
    with open(path, "w") as f:
        f.write(f"LIGGGHTS data file: MixerLab settled bed of {n} particles (benchmarks/peers/liggghts_deck.py)\n\n")
        f.write(f"{n} atoms\n2 atom types\n\n")
        for k, axis in enumerate("xyz"):
            f.write(f"{lo[k]:.9g} {hi[k]:.9g} {axis}lo {axis}hi\n")
        f.write("\nAtoms\n\n")
        rows = np.column_stack([np.arange(1, n + 1), np.ones(n), d, rho, x])
        np.savetxt(f, rows, fmt=["%d", "%d", "%.9e", "%.6g", "%.9e", "%.9e", "%.9e"])
        f.write("\nVelocities\n\n")
        np.savetxt(f, np.column_stack([np.arange(1, n + 1), v, w]), fmt=["%d"] + ["%.9e"] * 6)
    return n


def write_blade_stl(path: Path, blade: Blade, max_edge: float = 0.0) -> int:
    """The blade plates as one closed triangle mesh (plate k at angle k pi / plates about z), optionally
    subdivided to edges of at most `max_edge` [m]. Returns the number of triangles."""
    import trimesh

    if not blade.full_plates:
        raise ValueError("only even arm counts (plates spanning the diameter) are written")
    parts = []
    for k in range(blade.plates):
        plate = trimesh.creation.box(extents=(2.0 * blade.tip_radius, blade.thickness, blade.height))
        plate.apply_translation((0.0, 0.0, blade.floor_clearance + 0.5 * blade.height))
        plate.apply_transform(trimesh.transformations.rotation_matrix(k * math.pi / blade.plates, (0, 0, 1)))
        parts.append(plate)
    mesh = trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0]
    if max_edge > 0:
        vertices, faces = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=max_edge)
        mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.export(path, file_type="stl_ascii")
    return len(mesh.faces)


def _pair_matrix(name: str, m) -> str:
    values = " ".join(f"{v:.9g}" for row in m for v in row)
    return f"fix m_{name} all property/global {name} peratomtypepair 2 {values}"


def deck_text(scene: Scene, table: dict, steps: int, warmup: int, repeats: int, thermo: int,
              processors: str = "* * 1") -> str:
    """The LIGGGHTS input deck (reads data.mixer and blade.stl from its own directory)."""
    shell, blade = scene.shell, scene.impeller
    period = 60.0 / scene.rpm
    axis_z = 1.0 if scene.direction > 0 else -1.0  # right-handed rotation about +z = anticlockwise seen from above
    model = "model hooke/stiffness tangential history"
    keys = "absolute_damping on limitForce on"  # model keywords go after the wall style and its args
    gx, gy, gz = scene.gravity
    g = math.sqrt(gx * gx + gy * gy + gz * gz)
    lines = [
        "# MixerLab throughput scene (benchmarks/throughput.py) in LIGGGHTS 3.8",
        "# generated by benchmarks/peers/liggghts_deck.py; mapping of the contact law in benchmarks/peers/README.md",
        "units           si",
        "atom_style      granular",
        "atom_modify     map array",
        "boundary        f f f",
        "newton          off",
        "communicate     single vel yes",
        f"processors      {processors}",
        "read_data       data.mixer",
        f"neighbor        {scene.skin:.9g} bin",
        "neigh_modify    delay 0",
        "",
        "# contact law per type pair (1 particles, 2 walls); damping coefficients absolute [N s/m]",
        _pair_matrix("kn", table["kn"]),
        _pair_matrix("kt", table["kt"]),
        _pair_matrix("gamman_abs", table["gamman_abs"]),
        _pair_matrix("gammat_abs", table["gammat_abs"]),
        _pair_matrix("coefficientFriction", table["coefficientFriction"]),
        f"pair_style      gran {model} {keys}",
        "pair_coeff      * *",
        f"timestep        {scene.time_step():.9g}",
        f"fix             gravi all gravity {g:.9g} vector {gx / g:.9g} {gy / g:.9g} {gz / g:.9g}",
        "",
        "# walls: floor z = 0, shell r = R (primitives), blade (mesh) turning about +z",
        f"fix             floor all wall/gran {model} primitive type 2 zplane 0.0 {keys}",
        f"fix             shell all wall/gran {model} primitive type 2 zcylinder {shell.radius:.9g} 0.0 0.0 {keys}",
        "fix             blade all mesh/surface file blade.stl type 2",
        f"fix             bladewall all wall/gran {model} mesh n_meshes 1 meshes blade {keys}",
        f"fix             spin all move/mesh mesh blade rotate origin 0. 0. 0. axis 0. 0. {axis_z:g} period {period:.9g}",
        "fix             integr all nve/sphere",
        *sanity_and_runs(thermo, warmup, steps, repeats),
    ]
    return "\n".join(lines) + "\n"


def prepare(workdir: Path | str = DEFAULT_WORKDIR, steps: int = 2000, warmup: int = 200, repeats: int = 1,
            thermo: int = 500, mesh_edge: float = 0.0, processors: str = "* * 1",
            particles: int = PARTICLES, settle_s: float = SETTLE_S) -> dict:
    """Write data.mixer, blade.stl and in.mixer into workdir; return what was written and the mapping."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    scene, state = bench_state(particles, settle_s)
    table = contact_table(scene)
    atoms = write_data(workdir / "data.mixer", scene, state)
    triangles = write_blade_stl(workdir / "blade.stl", scene.impeller, mesh_edge)
    (workdir / "in.mixer").write_text(deck_text(scene, table, steps, warmup, repeats, thermo, processors))
    info = {"workdir": str(workdir), "atoms": atoms, "triangles": triangles, "steps": steps, "warmup": warmup,
            "repeats": repeats, "dt": scene.time_step(), "rpm": scene.rpm, "table": table}
    (workdir / "deck.json").write_text(json.dumps(info, indent=1))
    return info


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("workdir", nargs="?", default=str(DEFAULT_WORKDIR))
    ap.add_argument("--steps", type=int, default=2000, help="steps per timed run")
    ap.add_argument("--warmup", type=int, default=200, help="untimed steps before the timed runs")
    ap.add_argument("--repeats", type=int, default=1, help="timed runs in the deck")
    ap.add_argument("--thermo", type=int, default=500)
    ap.add_argument("--mesh-edge", type=float, default=0.0, help="subdivide the blade mesh to edges <= this [m]; 0: 12 triangles")
    args = ap.parse_args(argv)
    info = prepare(args.workdir, args.steps, args.warmup, args.repeats, args.thermo, args.mesh_edge)
    t = info["table"]
    print(f"wrote {info['workdir']}: {info['atoms']} atoms, blade {info['triangles']} triangles, dt {info['dt']:g} s")
    print(f"m_mean {t['m_mean_kg']:.4e} kg, zeta {t['zeta_pp']:.6f}")
    for name in ("kn", "kt", "gamman_abs", "gammat_abs", "coefficientFriction"):
        print(f"  {name:<20} pp {t[name][0][0]:.6g}  pw {t[name][0][1]:.6g}")
    print(f"  c_n pp over the size range {t['cn_pp_range'][0]:.6g}-{t['cn_pp_range'][1]:.6g}, "
          f"pw {t['cn_pw_range'][0]:.6g}-{t['cn_pw_range'][1]:.6g}")


if __name__ == "__main__":
    main()


def sanity_and_runs(thermo: int, warmup: int, steps: int, repeats: int) -> list[str]:
    """The deck's end, LIGGGHTS' and LAMMPS' alike: the sanity thermo columns, an untimed warm-up run
    and `repeats` timed runs of `steps`."""
    return [
        "",
        "# sanity: atom count, mean speed, mean azimuthal speed (> 0: anticlockwise about +z), furthest radius and height",
        "variable        spd atom sqrt(vx*vx+vy*vy+vz*vz)",
        "variable        rxy atom sqrt(x*x+y*y)",
        "variable        vth atom (x*vy-y*vx)/(v_rxy+1e-12)",
        "compute         vmean all reduce ave v_spd",
        "compute         vtheta all reduce ave v_vth",
        "compute         rmax all reduce max v_rxy",
        "compute         zmax all reduce max z",
        "thermo_style    custom step atoms ke c_vmean c_vtheta c_rmax c_zmax cpu",
        f"thermo          {thermo}",
        "thermo_modify   lost warn norm no",
        "",
        f"run             {warmup}",
        *[f"run             {steps}"] * repeats,
    ]
