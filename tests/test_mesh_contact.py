"""Sphere-mesh contact (kernels/mesh.py), float32 as in a run: the mesh reproduces the analytic blade
plate, a flat or convex patch gives one contact wherever the sphere is, a concave corner two, the
spring survives a shared edge, and the grid finds what a loop over all triangles finds.

Tolerances: coordinates are float32 near 0.05 m (ulp 3.7e-9 m); a computed overlap carries a few
ulps, so forces K_N * delta (~0.1 N) agree to about 1e-4 relative with the float64 expectation.
"""
import math

import numpy as np
import pytest
import taichi as ti
import trimesh

from mixerlab.kernels import mesh as kernel_mesh
from mixerlab.kernels.law import spring_dashpot
from mixerlab.engine import bulk, runtime
from mixerlab.engine.fields import MeshModel, MeshSlots
from mixerlab.kernels.mesh import mesh_sum
from mixerlab.kernels.walls import blade_contact
from mixerlab.model import mesh as model_mesh
from mixerlab.model.mesh import ImpellerMesh, box_mesh, build_grid, pitched_mesh

N = 512
R = 0.00075
ROOT_M = math.sqrt(2500.0 * 4.0 / 3.0 * math.pi * R ** 3)
K_N, K_T, MU, DT = 1000.0, 1000.0 * 2.0 / 7.0, 0.4, 1e-5
B_N, B_T = 2 * 0.3 * math.sqrt(K_N), 2 * 0.3 * math.sqrt(K_T)
PLATE_LO, PLATE_HI = (0.004, -0.0025, 0.001), (0.05, 0.0025, 0.021)  # a plate's box (along, across, height) [m]
FAR = 10.0  # [m] parks unused probe particles away from every surface
REL = 1e-4  # see the module docstring


def forget(hist: MeshSlots) -> None:
    """Every mesh contact of hist forgotten, the dropped counts zeroed."""
    bulk.fill(hist, dict.fromkeys(MeshSlots.PER_PARTICLE, 0))


class Probe:
    """N particles' inputs and what a harness kernel returns for them."""

    def __init__(self):
        vec = lambda: ti.Vector.field(3, ti.f32, N)  # noqa: E731
        self.x, self.v, self.omega, self.force, self.torque, self.point, self.normal = (vec() for _ in range(7))
        self.worst, self.power, self.moment, self.delta = (ti.field(ti.f32, N) for _ in range(4))

    def load(self, x, v=None, omega=None):
        for field, value, fill in ((self.x, x, FAR), (self.v, v, 0.0), (self.omega, omega, 0.0)):
            a = np.full((N, 3), fill, np.float32)
            if value is not None:
                a[:len(value)] = value
            field.from_numpy(a)

    def read(self, n):
        names = ("force", "torque", "worst", "power", "moment", "point", "normal", "delta")
        return {k: getattr(self, k).to_numpy()[:n].astype(np.float64) for k in names}


@ti.kernel
def _mesh_kernel(p: ti.template(), mesh: ti.template(), hist: ti.template(), spin: float, cos_a: float, sin_a: float):
    for i in range(N):
        f, t, w, pw, mo = mesh_sum(i, p.x[i], p.v[i], p.omega[i], R, ROOT_M, K_N, B_N, K_T, B_T, MU, DT, True, spin,
                                   cos_a, sin_a, mesh, hist)
        p.force[i], p.torque[i], p.worst[i], p.power[i], p.moment[i] = f, t, w, pw, mo


@ti.kernel
def _plate_kernel(p: ti.template(), spin: float, cos_a: float, sin_a: float):
    """wall_sum's blade-plate slot for the plate PLATE_LO..PLATE_HI at angle a, with a fresh spring."""
    for i in range(N):
        delta, n, q = blade_contact(p.x[i], R, cos_a, sin_a, ti.Vector(PLATE_LO), ti.Vector(PLATE_HI))
        f = ti.Vector([0.0, 0.0, 0.0])
        wall_v = spin * ti.Vector([-q[1], q[0], 0.0])
        if delta > 0:
            v_rel = p.v[i] - R * p.omega[i].cross(n) - wall_v
            f, _ = spring_dashpot(n, delta, v_rel, ROOT_M, ti.Vector([0.0, 0.0, 0.0]), K_N, B_N, K_T, B_T, MU, DT, True)
        p.force[i], p.torque[i], p.worst[i] = f, -R * n.cross(f), ti.max(delta, 0.0) / (2 * R)
        p.power[i], p.moment[i] = f.dot(wall_v), q[0] * f[1] - q[1] * f[0]
        p.point[i], p.normal[i], p.delta[i] = q, n, delta


@pytest.fixture(scope="module")
def rt():
    """Taichi as mixerlab's runtime starts it (float32, IEEE arithmetic), a probe and histories."""
    runtime.init("cpu", "float32")  # through mixerlab's runtime, so later simulators know what is running

    class Runtime:
        probe = Probe()
        hist = MeshSlots(N, ti.f32)
        hist1 = MeshSlots(N, ti.f32, slots=1)

        def mesh(self, x, mesh, v=None, omega=None, spin=0.0, angle=0.0, hist=None, clear=True):
            hist = hist or self.hist
            if clear:
                forget(hist)
            self.probe.load(x, v, omega)
            _mesh_kernel(self.probe, mesh, hist, spin, math.cos(angle), math.sin(angle))
            out = self.probe.read(len(x))
            active = hist.active.to_numpy()[:len(x)]
            out["contacts"] = active.sum(axis=1)
            out["point"] = (hist.point.to_numpy()[:len(x)] * active[..., None]).sum(axis=1)  # of a lone contact
            out["xi"] = hist.xi.to_numpy()[:len(x)].sum(axis=1)
            out["dropped"] = hist.dropped.to_numpy()[:len(x)]
            return out

        def plate(self, x, v=None, omega=None, spin=0.0, angle=0.0):
            self.probe.load(x, v, omega)
            _plate_kernel(self.probe, spin, math.cos(angle), math.sin(angle))
            return self.probe.read(len(x))

    return Runtime()


def fields(tm, margin=2 * R, cell=None):
    mesh = ImpellerMesh.from_trimesh(tm)
    return MeshModel(mesh, build_grid(mesh, margin, cell), ti.f32)


LO, HI = np.array(PLATE_LO), np.array(PLATE_HI)


@pytest.fixture(scope="module")
def plate(rt):
    return fields(box_mesh(LO, HI))


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def box_distance(q, lo, hi):
    """(distance to the box, inside depth) of points q in the box frame, float64."""
    outside = np.linalg.norm(q - np.clip(q, lo, hi), axis=1)
    depth = np.minimum(q - lo, hi - q).min(axis=1)
    return outside, depth


def test_kernel_band_is_the_one_the_tolerance_assumes():
    """ImpellerMesh.tolerance covers twice the kernel's boundary band: both must use one BAND."""
    assert kernel_mesh.BAND == model_mesh.BAND


@pytest.mark.slow
def test_mesh_plate_equals_analytic_plate(rt, plate):
    """A box mesh of one plate and kernels.walls.blade_contact agree at faces, edges, corners and a
    centre less than r inside, at three impeller angles: overlap, normal and contact point (a still
    sphere: F = K_N delta n), then force, torque, power and moment of a moving sphere on a turning
    impeller (damping and friction included). Both work in float32 from the same rotated centre:
    contact points agree to POS = 1e-8 m (3 ulp at 0.05 m); a normal to POS / distance, so with the
    centre >= 0.2 r off the surface forces agree to K_N * 5 POS (5e-5 N of forces up to 0.75 N)."""
    pos, lo, hi, mesh = 1e-8, LO, HI, plate
    rng = np.random.default_rng(7)
    q = rng.uniform(lo - R, hi + R, (400000, 3))
    outside, depth = box_distance(q, lo, hi)
    q = q[((outside > 0.2 * R) & (outside < 0.98 * R)) | ((outside == 0) & (depth < 0.9 * R))]
    kinds = np.sum((q < lo) | (q > hi), axis=1)  # 0 inside, 1 face, 2 edge, 3 corner region
    q = np.concatenate([q[kinds == k][:N // 4] for k in range(4)])
    assert len(q) > 0.9 * N
    v, omega = rng.normal(0, 0.05, q.shape), rng.normal(0, 20.0, q.shape)
    f_tol = K_N * 5 * pos
    for angle in (0.0, 0.7, 2.5):
        x = q @ rot_z(angle).T
        ref, got = rt.plate(x, angle=angle), rt.mesh(x, mesh, angle=angle)
        assert np.all(got["contacts"] == 1)
        assert np.allclose(got["worst"] * 2 * R, ref["delta"], rtol=0, atol=pos)
        assert np.allclose(got["force"], K_N * ref["delta"][:, None] * ref["normal"], rtol=0, atol=f_tol)
        assert np.allclose(got["point"] @ rot_z(angle).T, ref["point"], rtol=0, atol=pos)
        ref, got = rt.plate(x, v, omega, spin=10.5, angle=angle), rt.mesh(x, mesh, v, omega, spin=10.5, angle=angle)
        assert np.allclose(got["force"], ref["force"], rtol=0, atol=f_tol)
        assert np.allclose(got["torque"], ref["torque"], rtol=0, atol=f_tol * R)
        assert np.allclose(got["power"], ref["power"], rtol=0, atol=f_tol * 10.5 * PLATE_HI[0])
        assert np.allclose(got["moment"], ref["moment"], rtol=0, atol=f_tol * PLATE_HI[0])


@pytest.mark.slow
def test_centre_deep_inside_or_on_the_surface_gives_no_nan(rt, plate):
    """Deeper than r inside the plate the mesh gives nothing (a documented limit); a centre exactly on
    a face, an edge or a corner gets one finite push, K_N r along a face normal there."""
    lo, hi = LO, HI
    x = np.array([0.5 * (lo + hi), [0.02, 0.0, hi[2]], [0.02, hi[1], hi[2]], hi])
    got = rt.mesh(x, plate)
    assert np.all(np.isfinite(got["force"])) and np.all(got["force"][0] == 0)
    assert np.linalg.norm(got["force"][1:], axis=1) == pytest.approx([K_N * R] * 3, rel=REL)
    assert got["force"][1] / (K_N * R) == pytest.approx([0, 0, 1], abs=REL)


# three open flat patches in one tilted plane: a square of two triangles, a 2 x 2 grid of squares
# (each two triangles), a hexagonal fan of six; (u, w) in-plane coordinates [m]
SIDE = 0.01
FRAME = trimesh.transformations.rotation_matrix(0.4, (1, 2, 3))[:3, :3]  # columns: e_u, e_w, normal
ORIGIN = np.array([0.01, -0.02, 0.015])
SQUARE, GRID, FAN = np.array([0.0, 0.0]), np.array([0.03, 0.0]), np.array([0.06, 0.0])  # (u, w) of each patch


def in_plane(uw, h=0.0):
    """World point at in-plane (u, w) and height h above the patches' plane [m]."""
    uw = np.atleast_2d(uw)
    return ORIGIN + uw @ FRAME[:, :2].T + np.outer(np.broadcast_to(h, len(uw)), FRAME[:, 2])


def _patches():
    square = [[0, 0], [SIDE, 0], [SIDE, SIDE], [0, SIDE]], [[0, 1, 2], [0, 2, 3]]
    grid = [[i * SIDE / 2, j * SIDE / 2] for j in range(3) for i in range(3)]
    grid_f = [f for j in range(2) for i in range(2) for f in
              ([3 * j + i, 3 * j + i + 1, 3 * j + i + 4], [3 * j + i, 3 * j + i + 4, 3 * j + i + 3])]
    fan = [[0, 0]] + [[0.5 * SIDE * math.cos(k * math.pi / 3), 0.5 * SIDE * math.sin(k * math.pi / 3)] for k in range(6)]
    fan_f = [[0, 1 + k, 1 + (k + 1) % 6] for k in range(6)]
    parts = [trimesh.Trimesh(in_plane(np.array(v) + at), f, process=False)
             for (v, f), at in (((square), SQUARE), ((grid, grid_f), GRID), ((fan, fan_f), FAN))]
    return trimesh.util.concatenate(parts)


@pytest.fixture(scope="module")
def patches(rt):
    tm = _patches()
    assert not ImpellerMesh.from_trimesh(tm).closed and len(tm.faces) == 2 + 8 + 6
    return fields(tm)


TOLERANCE = ImpellerMesh.from_trimesh(_patches()).tolerance


def _line(a, b, n):
    return np.linspace(a, b, n)


def _one_plane_contact(got, tolerance, sign=1.0, delta=0.2 * R):
    """Every sphere feels exactly one contact: K_N delta (to REL) along +-the plane normal (to the
    angle tolerance / (r - delta) by which the mesh tolerance may tilt it)."""
    assert np.all(got["contacts"] == 1)
    force = np.linalg.norm(got["force"], axis=1)
    assert force == pytest.approx(np.full(len(force), K_N * delta), rel=REL)
    tilt = np.linalg.norm(got["force"] / force[:, None] - sign * FRAME[:, 2], axis=1)
    assert tilt.max() <= tolerance / (R - delta) + REL


@pytest.mark.slow
def test_flat_patch_gives_one_contact_everywhere(rt, patches):
    """Spheres (overlap 0.2 r) along paths over the patches: across and along the square's shared
    diagonal, across the grid's edges and through its centre vertex (6 triangles), over the fan's
    centre (6 triangles), each also within 1e-9..1e-5 m of the shared features. The force is that
    of one plane contact everywhere, to REL: no spike at an edge or vertex, no gap."""
    h = 0.8 * R
    tiny = np.array([0.0, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5])
    turns = np.linspace(0, 2 * math.pi, 12, endpoint=False)
    around = (tiny[:, None, None] * np.stack([np.cos(turns), np.sin(turns)], axis=1)[None]).reshape(-1, 2)
    half, quarter = 0.5 * SIDE, 0.25 * SIDE
    paths = [
        SQUARE + _line([0.2 * SIDE, 0.8 * SIDE], [0.8 * SIDE, 0.2 * SIDE], 121),  # across the diagonal
        SQUARE + _line([0.1 * SIDE, 0.1 * SIDE], [0.9 * SIDE, 0.9 * SIDE], 81),  # along it
        SQUARE + [half, half] + around,  # near the diagonal's midpoint
        GRID + _line([0.05 * SIDE, half], [0.95 * SIDE, half], 91),  # along a shared grid line, over the centre
        GRID + _line([quarter, 0.05 * SIDE], [quarter, 0.95 * SIDE], 91),  # across two grid lines
        GRID + _line([0.05 * SIDE, 0.05 * SIDE], [0.95 * SIDE, 0.95 * SIDE], 91),  # along the diagonals
        GRID + [half, half] + around,
        FAN + around,
        FAN + _line([-0.4 * SIDE, 0.01 * SIDE], [0.4 * SIDE, -0.01 * SIDE], 81),  # across the centre
        FAN + 0.2 * SIDE * np.stack([np.cos(turns), np.sin(turns)], axis=1),  # across every spoke
    ]
    uw = np.concatenate(paths)
    for chunk in range(0, len(uw), N):
        _one_plane_contact(rt.mesh(in_plane(uw[chunk:chunk + N], h), patches), TOLERANCE)


def test_open_patch_is_two_sided(rt, patches):
    """Below an open patch a sphere is pushed down: one contact, -K_N delta n."""
    uw = np.concatenate([SQUARE + [[0.3 * SIDE, 0.6 * SIDE], [0.5 * SIDE, 0.5 * SIDE]], FAN + [[0.0, 0.0]]])
    _one_plane_contact(rt.mesh(in_plane(uw, -0.8 * R), patches), TOLERANCE, sign=-1.0)


def test_spring_survives_shared_edges(rt, patches):
    """Spheres slide at 0.01 m/s (no slip: k_t xi << mu F_n) across the square's diagonal, through the
    grid's centre vertex and the fan's centre, 50 um per step: one contact all along, and the
    tangential spring grows by v dt every step, never reset where the contact changes triangle."""
    steps, speed = 161, 0.01
    starts = np.array([SQUARE + [0.1 * SIDE, 0.9 * SIDE], GRID + [0.1 * SIDE, 0.1 * SIDE], FAN + [-0.4 * SIDE, 0.0]])
    ends = np.array([SQUARE + [0.9 * SIDE, 0.1 * SIDE], GRID + [0.9 * SIDE, 0.9 * SIDE], FAN + [0.4 * SIDE, 0.0]])
    direction = (ends - starts) / np.linalg.norm(ends - starts, axis=1, keepdims=True)
    v = speed * direction @ FRAME[:, :2].T
    forget(rt.hist)
    for k in range(steps):
        uw = starts + (ends - starts) * k / (steps - 1)
        got = rt.mesh(in_plane(uw, 0.8 * R), patches, v=v, clear=False)
        assert np.all(got["contacts"] == 1)
        assert np.allclose(got["xi"], (k + 1) * DT * v, rtol=0, atol=REL * (k + 1) * DT * speed)
        assert got["force"] @ FRAME[:, 2] == pytest.approx([K_N * 0.2 * R] * 3, rel=REL)


def test_convex_box_corner_gives_one_contact_with_the_vertex_normal(rt, plate):
    """Over every corner of the plate (3 faces; 3 to 6 triangles meet there) and along directions
    in its normal cone, a sphere feels one contact along the centre's direction from the corner."""
    mesh = ImpellerMesh.from_trimesh(box_mesh(LO, HI))
    assert max(np.sum(mesh.triangles == v) for v in range(8)) == 6
    rng = np.random.default_rng(5)
    corners = np.array([[x, y, z] for x in (LO[0], HI[0]) for y in (LO[1], HI[1]) for z in (LO[2], HI[2])])
    outward = np.where(corners > 0.5 * (LO + HI), 1.0, -1.0)
    dirs = np.concatenate([np.ones((1, 3)), rng.uniform(0.05, 1.0, (30, 3)), [[1, 1e-6, 1], [1, 1, 1e-7]]])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    n = (outward[:, None, :] * dirs[None]).reshape(-1, 3)
    x = np.repeat(corners, len(dirs), axis=0) + 0.8 * R * n
    got = rt.mesh(x, plate)
    assert np.all(got["contacts"] == 1)
    assert np.allclose(got["force"], K_N * 0.2 * R * n, rtol=0, atol=REL * K_N * 0.2 * R)


def _l_prism(t=0.003, w=0.02, height=0.02, depth=0.02, at=(0.01, 0.01, 0.005)):
    """A closed L-shaped prism: a floor bar (top face z = 0) and a wall bar (face x = 0) meeting in a
    concave edge along y, then moved by `at` [m]."""
    poly = np.array([[-t, -t], [w, -t], [w, 0], [0, 0], [0, height], [-t, height]])  # (x, z), counter-clockwise
    fan = [[0, k, k + 1] for k in range(1, 5)]  # from (-t, -t), which sees every vertex
    v = np.array([[px, y, pz] for y in (0.0, depth) for px, pz in poly]) + at
    n = len(poly)
    caps = [[a, c, b] for a, b, c in fan] + [[a + n, b + n, c + n] for a, b, c in fan]
    sides = [f for k in range(n) for f in ([k, (k + 1) % n, (k + 1) % n + n], [k, (k + 1) % n + n, k + n])]
    tm = trimesh.Trimesh(v, caps + sides, process=False)
    if tm.volume < 0:
        tm.invert()
    return tm


@pytest.fixture(scope="module")
def l_prism(rt):
    tm = _l_prism()
    assert tm.is_watertight and tm.is_winding_consistent and ImpellerMesh.from_trimesh(tm).closed
    return fields(tm)


@pytest.mark.slow
def test_concave_corner_gives_two_contacts(rt, l_prism):
    """In the inside corner of the L a sphere touches the floor (overlap d1) and the wall (d2): two
    contacts, K_N (d2 x + d1 z); beside the corner, one. With one history slot the shallower of the
    two is dropped and counted."""
    at = np.array([0.01, 0.01, 0.005])
    d1, d2 = 0.2 * R, 0.35 * R
    ys = np.linspace(0.002, 0.018, 9)
    corner = at + np.stack([np.full_like(ys, R - d2), ys, np.full_like(ys, R - d1)], axis=1)
    beside = at + np.stack([np.full_like(ys, R + 0.001), ys, np.full_like(ys, R - d1)], axis=1)
    got = rt.mesh(np.concatenate([corner, beside]), l_prism)
    assert list(got["contacts"]) == [2] * 9 + [1] * 9
    assert np.allclose(got["force"][:9], K_N * np.array([d2, 0, d1]), rtol=0, atol=REL * K_N * d2)
    assert np.allclose(got["force"][9:], K_N * np.array([0, 0, d1]), rtol=0, atol=REL * K_N * d1)
    one = rt.mesh(corner, l_prism, hist=rt.hist1)
    assert list(one["dropped"]) == [1] * 9
    assert np.allclose(one["force"], K_N * np.array([d2, 0, 0]), rtol=0, atol=REL * K_N * d2)


@pytest.mark.slow
def test_grid_equals_all_triangles(rt):
    """The brute-force twin: on a pitched impeller, mesh_sum over the grid's cell and over a
    one-cell grid (every triangle, in the same order) give identical forces, torques, overlaps,
    power, moment and springs for random spheres near its surface, over two steps."""
    tm = pitched_mesh(tip_radius=0.05, hub_radius=0.008, height=0.02, thickness=0.003, floor_clearance=0.005)
    fine, brute = fields(tm), fields(tm, cell=1.0)
    assert np.prod(build_grid(ImpellerMesh.from_trimesh(tm), 2 * R).dims) > 50
    rng = np.random.default_rng(11)
    surface, faces = trimesh.sample.sample_surface(tm, N, seed=11)
    q = surface + tm.face_normals[faces] * rng.uniform(-0.5 * R, 1.2 * R, (N, 1))
    angle = 1.1
    x = q @ rot_z(angle).T
    v, omega = rng.normal(0, 0.05, x.shape), rng.normal(0, 20.0, x.shape)
    runs = []
    for mesh in (fine, brute):
        first = rt.mesh(x, mesh, v, omega, spin=7.0, angle=angle)
        second = rt.mesh(x + v * 1e-3, mesh, v, omega, spin=7.0, angle=angle + 7e-3, clear=False)
        runs.append((first, second))
    for a, b in zip(*runs):
        for key in a:
            assert np.array_equal(a[key], b[key]), key
    contacts = runs[0][0]["contacts"]
    assert np.sum(contacts >= 1) > 0.6 * N and np.sum(contacts >= 2) >= 1
