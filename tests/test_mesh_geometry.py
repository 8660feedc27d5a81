"""Impeller meshes (numpy): the loader's errors, the generated meshes, topology and the triangle grid."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from mixerlab.model.geometry import Blade
from mixerlab.model.mesh import ImpellerMesh, MeshError, box_mesh, build_grid, load_mesh, pitched_mesh

ROOT = Path(__file__).resolve().parents[1]
MESHES = ROOT / "presets" / "meshes"
PITCHED = dict(tip_radius=0.05, hub_radius=0.008, height=0.02, thickness=0.003, floor_clearance=0.005)
BOX_V = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]
BOX_F = [(1, 3, 2), (1, 4, 3), (5, 6, 7), (5, 7, 8), (1, 2, 6), (1, 6, 5), (2, 3, 7), (2, 7, 6), (3, 4, 8), (3, 8, 7),
         (4, 1, 5), (4, 5, 8)]  # a closed unit cube, 1-based, outward


def _obj(path, vertices=BOX_V, faces=BOX_F):
    lines = [f"v {x} {y} {z}" for x, y, z in vertices] + [f"f {a} {b} {c}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def _error(*args, **kwargs) -> str:
    with pytest.raises(MeshError) as err:
        load_mesh(*args, **kwargs)
    message = str(err.value)
    assert "\n" not in message
    return message


def test_loader_errors_name_the_setting(tmp_path):
    """Each fault gives a one-line MeshError naming the setting, its value and what is allowed."""
    cube = _obj(tmp_path / "cube.obj")
    assert "impeller.mesh_path" in _error(tmp_path / "missing.stl") and "no such file" in _error(tmp_path / "missing.stl")
    assert "'.step'" in _error(tmp_path / "part.step") and ".stl, .obj, .ply" in _error(tmp_path / "part.step")
    (tmp_path / "junk.ply").write_text("hello\n")
    assert _error(tmp_path / "junk.ply").startswith("impeller.mesh_path") and "cannot be read" in _error(tmp_path / "junk.ply")
    assert "no triangles" in _error(_obj(tmp_path / "points.obj", faces=[]))
    nan = _obj(tmp_path / "nan.obj", vertices=BOX_V[:2] + [("nan", 1, 0)] + BOX_V[3:])
    assert "non-finite" in _error(nan) and "first index 2" in _error(nan)
    for scale in (0.0, -1.0, float("nan"), float("inf"), "1"):
        assert _error(cube, scale=scale).startswith(f"impeller.mesh_scale = {scale!r}: must be a finite number > 0")
    for offset in ((0, 0), (0, 0, float("nan")), ("a", 0, 0), None):
        assert _error(cube, offset=offset).startswith("impeller.mesh_offset_{x,y,z}_m")
    flat = _obj(tmp_path / "flat.obj", vertices=BOX_V + [(0.2, 0.2, 0.5), (0.4, 0.4, 0.5), (0.6, 0.6, 0.5)],
                faces=BOX_F + [(9, 10, 11)])  # a cube plus a zero-area (collinear) triangle, index 12
    assert "degenerate triangles: 1" in _error(flat) and "first index 12" in _error(flat)
    wide = _error(cube, offset=(0.5, 0, 0), shell_radius=1.2, shell_height=2)
    assert wide.startswith("impeller.mesh_offset_{x,y,z}_m = (0.5, 0.0, 0.0)") and "radius" in wide and "1.2" in wide
    assert "z = -0.5" in _error(cube, offset=(0, 0, -0.5), shell_radius=2, shell_height=2)
    assert "allowed 0 <= z <= 0.5" in _error(cube, shell_radius=2, shell_height=0.5)
    lidless = _obj(tmp_path / "lidless.obj", faces=BOX_F[:2] + BOX_F[4:])
    assert "not closed" in _error(lidless) and "4 open" in _error(lidless)
    assert not load_mesh(lidless, need_closed=False).closed
    inside = load_mesh(cube, scale=0.01, offset=(0, 0, 0), shell_radius=0.0142, shell_height=0.01)
    assert inside.closed and inside.vertices.max() == pytest.approx(0.01)


@pytest.mark.parametrize("make, parts", [
    (lambda: box_mesh((0, 0, 0), (0.01, 0.02, 0.03)), [12]),
    *[(lambda arms=arms: Blade(arms, 0.068, 0.02, 0.005, 0.001).mesh(), [12] * plates)
      for arms, plates in ((1, 1), (2, 1), (3, 3), (4, 2))],
    (lambda: pitched_mesh(**PITCHED), [128, 12, 12, 12])])  # a 32-sided hub, then the blades
def test_generated_meshes_are_closed_components(make, parts):
    """The built-in impellers: every component (its triangles in order) is closed with outward
    normals, so the whole mesh counts as closed."""
    tm = make()
    mesh = ImpellerMesh.from_trimesh(tm)
    assert mesh.closed and np.all(mesh.neighbours >= 0) and len(tm.faces) == sum(parts)
    for start, size in zip(np.cumsum([0] + parts[:-1]), parts):
        part = trimesh.Trimesh(tm.vertices, tm.faces[start:start + size])
        assert part.is_watertight and part.is_winding_consistent and part.volume > 0


def test_blade_and_pitched_dimensions():
    """The blade's plates are the analytic boxes; the pitched blades reach tip_radius and lean 45 degrees."""
    two = ImpellerMesh.from_trimesh(Blade(2, 0.068, 0.02, 0.005, 0.001).mesh())
    assert two.vertices.min(axis=0) == pytest.approx([-0.068, -0.0025, 0.001], abs=1e-15)
    assert two.vertices.max(axis=0) == pytest.approx([0.068, 0.0025, 0.021], abs=1e-15)
    three = ImpellerMesh.from_trimesh(Blade(3, 0.068, 0.02, 0.005, 0.0).mesh())
    assert np.hypot(three.vertices[:, 0], three.vertices[:, 1]).max() == pytest.approx(np.hypot(0.068, 0.0025), rel=1e-12)
    tm = pitched_mesh(**PITCHED)
    x = tm.vertices
    assert np.hypot(x[:, 0], x[:, 1]).max() == pytest.approx(0.05, rel=1e-12)
    assert [x[:, 2].min(), x[:, 2].max()] == pytest.approx([0.005, 0.025], abs=1e-15)
    blade_normals = tm.face_normals[128:140]  # the first blade (after the 32-sided hub's 128 triangles)
    assert np.sort(np.abs(blade_normals[:, 2]))[-4:] == pytest.approx([np.sqrt(0.5)] * 4, rel=1e-12)


def test_topology_of_a_box():
    """Neighbours are mutual, each perpendicular is a unit vector in the neighbour's plane, across the
    shared edge and into it; owners are the lowest incident triangle; vertex edges are unit."""
    mesh = ImpellerMesh.from_trimesh(box_mesh((0, 0, 0), (1, 2, 3)))
    x, tris = mesh.vertices, mesh.triangles
    for t in range(len(tris)):
        for k in range(3):
            nb, m = mesh.neighbours[t, k], mesh.neighbour_perp[t, k]
            a, b = tris[t, k], tris[t, (k + 1) % 3]
            assert {a, b} <= set(tris[nb]) and t in mesh.neighbours[nb]
            assert np.linalg.norm(m) == pytest.approx(1) and abs(m @ (x[b] - x[a])) < 1e-12
            assert abs(m @ mesh.normals[nb]) < 1e-12 and m @ (x[tris[nb]].mean(axis=0) - x[a]) > 0
            assert mesh.edge_owner[t, k] == min(t, nb)
    for v in range(len(x)):
        assert mesh.vertex_owner[v] == np.nonzero((tris == v).any(axis=1))[0].min()
        dirs = mesh.vertex_dirs[mesh.vertex_start[v]:mesh.vertex_start[v + 1]]
        neighbours = {int(w) for t in tris if v in t for w in t if w != v}
        assert len(dirs) == len(neighbours) and np.allclose(np.linalg.norm(dirs, axis=1), 1)


@pytest.mark.parametrize("cell", [None, 0.004])
def test_grid_lists_every_triangle_within_the_margin(cell):
    """Brute force: every triangle within `margin` of a point is in the list of the point's cell."""
    mesh = ImpellerMesh.from_trimesh(pitched_mesh(**PITCHED))
    margin = 0.001
    grid = build_grid(mesh, margin, cell)
    rng = np.random.default_rng(3)
    surface = mesh.vertices[mesh.triangles].mean(axis=1)[rng.integers(0, len(mesh.triangles), 300)]
    points = np.concatenate([surface + rng.normal(0, 0.5 * margin, surface.shape),
                             rng.uniform(grid.origin, grid.origin + grid.cell * grid.dims, (300, 3))])
    corners = mesh.vertices[mesh.triangles]
    near_total = 0
    for p in points:
        closest = trimesh.triangles.closest_point(corners, np.tile(p, (len(corners), 1)))
        near = set(np.nonzero(np.linalg.norm(closest - p, axis=1) <= margin)[0])
        c = grid.cell_of(p)
        listed = set(grid.items[grid.start[c]:grid.start[c + 1]]) if c >= 0 else set()
        assert near <= listed
        near_total += len(near)
    assert near_total > 300  # the check saw many near triangles
    assert all(np.all(np.diff(grid.items[a:b]) > 0) for a, b in zip(grid.start[:-1], grid.start[1:]))  # increasing


def test_committed_meshes_are_the_generator_output(tmp_path):
    """presets/meshes/*.stl are what make_meshes.py writes now (from the paper preset's TOML), and
    they load in millimetres inside the paper's shell (R = 70 mm, 80 mm high) as closed meshes."""
    subprocess.run([sys.executable, str(MESHES / "make_meshes.py"), "--out", str(tmp_path)], check=True, capture_output=True)
    for name in ("paper-blade.stl", "pitched-3.stl"):
        assert (tmp_path / name).read_bytes() == (MESHES / name).read_bytes()
        assert load_mesh(MESHES / name, scale=0.001, shell_radius=0.07, shell_height=0.08).closed
    paper = load_mesh(MESHES / "paper-blade.stl", scale=0.001)
    assert paper.vertices.min(axis=0) == pytest.approx([-0.068, -0.0025, 0.0], abs=1e-9)
    assert paper.vertices.max(axis=0) == pytest.approx([0.068, 0.0025, 0.02], abs=1e-9)
