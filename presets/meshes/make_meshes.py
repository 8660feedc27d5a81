"""Write the preset impeller meshes as binary STL in millimetres (presets use mesh_scale = 0.001).

paper-blade.stl, fast-blade.stl: the blades of presets/paper-blade-quadrants.toml and
fast-blade-quadrants.toml ([shell] and [impeller] blade_* keys: tip at half the span, or at the
shell radius less the wall clearance when the span is 0).
pitched-3.stl: three blades inclined 45 degrees on a hub, for a shell of radius 70 mm.

    python presets/meshes/make_meshes.py [--out DIR]    (default: this folder)
"""
import argparse
from pathlib import Path

from mixerlab.model.geometry import impeller_for
from mixerlab.model.mesh import pitched_mesh
from mixerlab.settings.config import Config

HERE = Path(__file__).resolve().parent
PRESETS = HERE.parent
MM_PER_M = 1000.0
PITCHED = dict(blades=3, tip_radius=0.050, hub_radius=0.008, height=0.020, thickness=0.003, pitch_deg=45.0,
               floor_clearance=0.005)  # [m]


def preset_blade(name: str):
    """The blade of the shipped preset `name` (model.geometry.Blade.mesh), in metres."""
    return impeller_for(Config.from_toml(PRESETS / f"{name}.toml"), "blade").mesh()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE, help="folder to write the STL files into")
    out = parser.parse_args(argv).out
    out.mkdir(parents=True, exist_ok=True)
    meshes = (("paper-blade.stl", preset_blade("paper-blade-quadrants")),
              ("fast-blade.stl", preset_blade("fast-blade-quadrants")), ("pitched-3.stl", pitched_mesh(**PITCHED)))
    for name, mesh in meshes:
        mesh.apply_scale(MM_PER_M)
        mesh.export(out / name)
        print(f"{out / name}: {len(mesh.faces)} triangles, watertight {mesh.is_watertight}")


if __name__ == "__main__":
    main()
