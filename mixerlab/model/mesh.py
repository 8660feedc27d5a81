"""Impeller meshes (numpy + trimesh, no Taichi): load and validate a triangle mesh, the topology the
sphere-mesh contact needs, a uniform grid of triangles, and the built-in impellers as meshes.

Everything is in the impeller's body frame (the impeller at angle 0, turning about +z), in metres.
A closed mesh may be several overlapping closed components (the blades here are unions of boxes
drawn as overlapping closed boxes: no boolean engine is installed); each component is watertight.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # trimesh is imported where it is used: ~0.4 s a process, for mesh impellers only
    import trimesh

EXTENSIONS = (".stl", ".obj", ".ply")
DEGENERATE_REL = 1e-6  # a triangle is degenerate below (DEGENERATE_REL * bbox diagonal)^2 in area
BAND = 1e-5  # kernels/mesh.py: a point within BAND x a triangle's longest edge of its boundary is on it
ULP32 = 2.0 ** -23  # float32 round-off relative to a coordinate
MAX_CELLS = 1 << 20


class MeshError(ValueError):
    """A mesh setting or file that cannot be used; the one-line message names the setting."""


@dataclass(frozen=True)
class ImpellerMesh:
    """A triangle mesh with the topology of the contact kernel (kernels/mesh.py), body frame [m].

    Edge k of a triangle runs from its vertex k to vertex k+1 (mod 3). neighbours[t, k] is the
    triangle across edge k (-1: a boundary or non-manifold edge); neighbour_perp[t, k] the unit
    vector in that neighbour's plane, perpendicular to the edge, pointing into it (zeros without
    one). vertex_dirs[vertex_start[v]:vertex_start[v + 1]] are the unit directions of the edges
    leaving vertex v. edge_owner[t, k] and vertex_owner[v] are the lowest triangle index touching
    that edge or vertex: the one triangle that counts a contact there. closed: every edge is shared
    by exactly two consistently wound triangles (normals outward).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray
    neighbours: np.ndarray
    neighbour_perp: np.ndarray
    edge_owner: np.ndarray
    vertex_owner: np.ndarray
    vertex_start: np.ndarray
    vertex_dirs: np.ndarray
    closed: bool

    @classmethod
    def from_trimesh(cls, tm: trimesh.Trimesh) -> "ImpellerMesh":
        """The topology of a mesh whose vertices are in metres (an inside-out closed mesh is turned)."""
        closed = bool(tm.is_watertight and tm.is_winding_consistent)
        tris = np.asarray(tm.faces, dtype=np.int64)
        if closed and tm.volume < 0:
            tris = tris[:, ::-1]
        x = np.asarray(tm.vertices, dtype=np.float64)
        n_t, n_v = len(tris), len(x)
        cross = np.cross(x[tris[:, 1]] - x[tris[:, 0]], x[tris[:, 2]] - x[tris[:, 0]])
        normals = cross / np.linalg.norm(cross, axis=1, keepdims=True)
        ends = np.stack([tris, np.roll(tris, -1, axis=1)], axis=2)  # (T, 3, 2): edge k = k -> k+1
        key = (ends.min(axis=2) * n_v + ends.max(axis=2)).ravel()
        order = np.argsort(key, kind="stable")
        _, first, count = np.unique(key[order], return_index=True, return_counts=True)
        group = np.repeat(np.arange(len(first)), count)
        owner_of_group = np.minimum.reduceat(order // 3, first)
        edge_owner = np.empty(3 * n_t, dtype=np.int64)
        edge_owner[order] = owner_of_group[group]
        neighbours = np.full(3 * n_t, -1, dtype=np.int64)
        pairs = first[count == 2]
        e0, e1 = order[pairs], order[pairs + 1]
        neighbours[e0], neighbours[e1] = e1 // 3, e0 // 3
        neighbours = neighbours.reshape(n_t, 3)
        perp = np.zeros((n_t, 3, 3))
        t_idx, k_idx = np.nonzero(neighbours >= 0)
        nb = neighbours[t_idx, k_idx]
        a, b = x[tris[t_idx, k_idx]], x[tris[t_idx, (k_idx + 1) % 3]]
        m = np.cross(normals[nb], (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True))
        side = np.einsum("ij,ij->i", m, x[tris[nb]].mean(axis=1) - a)
        perp[t_idx, k_idx] = m * np.sign(side)[:, None]
        vertex_owner = np.full(n_v, n_t, dtype=np.int64)
        np.minimum.at(vertex_owner, tris.ravel(), np.repeat(np.arange(n_t), 3))
        undirected = np.unique(np.sort(ends.reshape(-1, 2), axis=1), axis=0)
        src = np.concatenate([undirected[:, 0], undirected[:, 1]])
        dst = np.concatenate([undirected[:, 1], undirected[:, 0]])
        by_src = np.argsort(src, kind="stable")
        dirs = x[dst[by_src]] - x[src[by_src]]
        vertex_start = np.concatenate([[0], np.cumsum(np.bincount(src, minlength=n_v))])
        return cls(vertices=x, triangles=tris.astype(np.int32), normals=normals, neighbours=neighbours.astype(np.int32),
                   neighbour_perp=perp, edge_owner=edge_owner.reshape(n_t, 3).astype(np.int32),
                   vertex_owner=vertex_owner.astype(np.int32), vertex_start=vertex_start.astype(np.int32),
                   vertex_dirs=dirs / np.linalg.norm(dirs, axis=1, keepdims=True), closed=closed)

    @property
    def edge_lengths(self) -> np.ndarray:
        """(T, 3) length of each triangle's edge k [m]."""
        x = self.vertices[self.triangles]
        return np.linalg.norm(np.roll(x, -1, axis=1) - x, axis=2)

    @property
    def tolerance(self) -> float:
        """Length [m] by which the kernel's region tests are loosened: twice the widest boundary band
        (BAND x the longest edge) plus 8 float32 ulps of the largest coordinate. A contact point may
        sit this far from the exact closest point of the mesh, which tilts the normal by at most
        tolerance / distance from the centre."""
        return 2 * BAND * float(self.edge_lengths.max()) + 8 * ULP32 * float(np.abs(self.vertices).max())


@dataclass(frozen=True)
class MeshGrid:
    """Uniform grid over the body frame: cell (ix, iy, iz) has index (ix * dims[1] + iy) * dims[2] + iz
    and lists items[start[c]:start[c + 1]], in increasing order, every triangle whose bounding box
    grown by `margin` [m] overlaps it. A sphere of radius <= margin therefore finds every triangle
    it can touch in the one cell holding its centre. origin [m], cell [m]."""

    origin: np.ndarray
    cell: float
    dims: np.ndarray
    start: np.ndarray
    items: np.ndarray
    margin: float

    def cell_of(self, point) -> int:
        """Index of the cell holding a body-frame point [m], -1 outside the grid."""
        ijk = np.floor((np.asarray(point, dtype=np.float64) - self.origin) / self.cell).astype(np.int64)
        if np.any(ijk < 0) or np.any(ijk >= self.dims):
            return -1
        return int((ijk[0] * self.dims[1] + ijk[1]) * self.dims[2] + ijk[2])


def build_grid(mesh: ImpellerMesh, margin: float, cell: float | None = None) -> MeshGrid:
    """The grid for spheres of radius <= margin [m] (the largest particle radius plus a skin).

    The cell size [m] is the margin unless given (a particle then reads only the triangles whose box
    comes within about a margin of its cell: a large flat face costs nothing to the particles away
    from it), grown until the grid has at most MAX_CELLS cells; the grid covers the mesh's box grown
    by the margin.
    """
    corners = mesh.vertices[mesh.triangles]
    lo_t, hi_t = corners.min(axis=1) - margin, corners.max(axis=1) + margin
    origin, span = lo_t.min(axis=0), hi_t.max(axis=0) - lo_t.min(axis=0)
    size = cell or margin
    size = max(size, float(np.prod(span) / MAX_CELLS) ** (1.0 / 3.0))
    dims = np.maximum(np.ceil(span / size).astype(np.int64), 1)
    while np.prod(dims) > MAX_CELLS:
        size *= 1.1
        dims = np.maximum(np.ceil(span / size).astype(np.int64), 1)
    first = np.clip(np.floor((lo_t - origin) / size).astype(np.int64), 0, dims - 1)
    last = np.clip(np.floor((hi_t - origin) / size).astype(np.int64), 0, dims - 1)
    cells, tris = [], []
    for t in range(len(corners)):
        ix, iy, iz = (np.arange(first[t, a], last[t, a] + 1) for a in range(3))
        ids = ((ix[:, None, None] * dims[1] + iy[None, :, None]) * dims[2] + iz[None, None, :]).ravel()
        cells.append(ids)
        tris.append(np.full(len(ids), t))
    cells, tris = np.concatenate(cells), np.concatenate(tris)
    order = np.lexsort((tris, cells))
    start = np.concatenate([[0], np.cumsum(np.bincount(cells, minlength=int(np.prod(dims))))])
    return MeshGrid(origin=origin, cell=size, dims=dims.astype(np.int32), start=start.astype(np.int32),
                    items=tris[order].astype(np.int32), margin=float(margin))


def load_mesh(path, scale=1.0, offset=(0.0, 0.0, 0.0), shell_radius=None, shell_height=None,
              need_closed=True) -> ImpellerMesh:
    """Read an STL, OBJ or PLY impeller (duplicate vertices merged), scale it to metres (`scale`:
    metres per file unit, 0.001 for mm) and move it by `offset` [m]; then validate it: finite,
    non-degenerate triangles, inside the shell (radius <= shell_radius, 0 <= z <= shell_height
    [m], when given) and, with need_closed, closed. Raises MeshError naming the setting."""
    where = f"impeller.mesh_path = '{path}'"
    number = isinstance(scale, (int, float, np.floating)) and not isinstance(scale, bool)
    if not (number and math.isfinite(scale) and scale > 0):
        raise MeshError(f"impeller.mesh_scale = {scale!r}: must be a finite number > 0 "
                        f"(metres per mesh unit, e.g. 0.001 for mm)")
    try:
        shift = np.asarray(offset, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        shift = np.full(3, np.nan)
    if not np.all(np.isfinite(shift)):
        raise MeshError(f"impeller.mesh_offset_{{x,y,z}}_m = {offset!r}: must be three finite numbers (x, y, z) [m]")
    file = Path(path)
    if file.suffix.lower() not in EXTENSIONS:
        raise MeshError(f"{where}: unsupported extension '{file.suffix}' (allowed: {', '.join(EXTENSIONS)})")
    if not file.is_file():
        raise MeshError(f"{where}: no such file")
    import trimesh

    try:
        tm = trimesh.load(file, force="mesh", process=False)
    except Exception as err:  # trimesh raises many types on a corrupt file
        reason = (str(err).splitlines() or [""])[0]
        raise MeshError(f"{where}: cannot be read as a triangle mesh ({type(err).__name__}: {reason})") from None
    faces = getattr(tm, "faces", np.zeros((0, 3)))
    if len(faces) == 0:
        raise MeshError(f"{where}: the file holds no triangles")
    bad = np.nonzero(~np.all(np.isfinite(tm.vertices), axis=1))[0]
    if len(bad):
        raise MeshError(f"{where}: vertices with a non-finite coordinate: {len(bad)} (first index {bad[0]}); "
                        f"all must be finite")
    tm.merge_vertices()
    tm.vertices = tm.vertices * scale + shift
    return _validated(tm, where, shell_radius, shell_height, need_closed, scale, shift)


def _validated(tm, where, shell_radius, shell_height, need_closed, scale, shift) -> ImpellerMesh:
    x = np.asarray(tm.vertices)
    diagonal = float(np.linalg.norm(x.max(axis=0) - x.min(axis=0)))
    degenerate = np.nonzero(tm.area_faces < (DEGENERATE_REL * diagonal) ** 2)[0]
    if len(degenerate):
        raise MeshError(f"{where}: degenerate triangles: {len(degenerate)} (area below (1e-6 x bounding-box diagonal)^2 = "
                        f"{(DEGENERATE_REL * diagonal) ** 2:.3g} m^2; first index {degenerate[0]}); repair the mesh")
    placed = f"impeller.mesh_offset_{{x,y,z}}_m = {tuple(float(v) for v in shift)!r} (with impeller.mesh_scale = {scale!r})"
    radius = np.hypot(x[:, 0], x[:, 1])
    slack = 1e-9 * max(shell_radius or 0.0, shell_height or 0.0)
    if shell_radius is not None and radius.max() > shell_radius + slack:
        raise MeshError(f"{placed}: the mesh reaches outside the shell: vertex {int(radius.argmax())} at radius "
                        f"{radius.max():.6g} m > shell radius {shell_radius:g} m")
    if shell_height is not None and (x[:, 2].min() < -slack or x[:, 2].max() > shell_height + slack):
        low = x[:, 2].min() < -slack
        v = int(x[:, 2].argmin() if low else x[:, 2].argmax())
        raise MeshError(f"{placed}: the mesh reaches outside the shell: vertex {v} at z = {x[v, 2]:.6g} m, "
                        f"allowed 0 <= z <= {shell_height:g} m")
    mesh = ImpellerMesh.from_trimesh(tm)
    if need_closed and not mesh.closed:
        open_edges = int(np.sum(mesh.neighbours < 0))
        raise MeshError(f"{where}: the mesh is not closed (watertight and consistently wound): {open_edges} open or "
                        f"non-manifold triangle edges; close it, or use an open mesh where it is allowed")
    return mesh


def box_mesh(lo, hi) -> trimesh.Trimesh:
    """A closed axis-aligned box from corner lo to corner hi [m]: 12 triangles, normals outward, each
    face split by the diagonal through corner lo or hi (so 6 triangles meet there, 4 at the others)."""
    import trimesh

    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    corners = np.array([[(hi if (v >> a) & 1 else lo)[a] for a in range(3)] for v in range(8)])  # bit a: axis a high
    quads = [(0, 2, 6, 4), (0, 1, 5, 4), (0, 1, 3, 2), (7, 5, 1, 3), (7, 6, 2, 3), (7, 6, 4, 5)]  # diagonal a-c
    faces = []
    for a, b, c, d in quads:
        for tri in ((a, b, c), (a, c, d)):
            outward = np.cross(corners[tri[1]] - corners[tri[0]], corners[tri[2]] - corners[tri[0]])
            faces.append(tri if outward @ (corners[list(tri)].mean(axis=0) - 0.5 * (lo + hi)) > 0 else tri[::-1])
    return trimesh.Trimesh(corners, faces, process=False)


def plates_mesh(lo, hi, angles) -> trimesh.Trimesh:
    """Closed boxes from corner lo to hi [m] (box_mesh), one turned about +z by each of angles [rad]:
    a blade's plates (model.geometry.Blade.mesh, whose Blade.box and plate_angles give them)."""
    import trimesh

    parts = []
    for angle in angles:
        box = box_mesh(lo, hi)
        box.apply_transform(trimesh.transformations.rotation_matrix(angle, (0, 0, 1)))
        parts.append(box)
    return trimesh.util.concatenate(parts)


def pitched_mesh(*, blades=3, tip_radius, hub_radius, height, thickness, pitch_deg=45.0, floor_clearance=0.0,
                 sections=32) -> trimesh.Trimesh:
    """A pitched-blade impeller as overlapping closed components: a hub cylinder (hub_radius, `sections`
    sides) and `blades` flat plates of `thickness`, each inclined pitch_deg from the horizontal about
    its radial axis, 2 k pi/blades apart; hub and blades fill floor_clearance..floor_clearance + height
    in z, and the blades' outer corners lie at tip_radius [m]."""
    import trimesh

    pitch = math.radians(pitch_deg)
    chord = (height - thickness * math.cos(pitch)) / math.sin(pitch)
    half_width = 0.5 * (chord * math.cos(pitch) + thickness * math.sin(pitch))
    if chord <= 0 or tip_radius ** 2 - half_width ** 2 <= hub_radius ** 2:
        raise ValueError(f"pitched_mesh: a blade of height {height:g} m and thickness {thickness:g} m at {pitch_deg:g} degrees "
                         f"does not fit between the hub (radius {hub_radius:g} m) and the tip ({tip_radius:g} m)")
    reach = math.sqrt(tip_radius ** 2 - half_width ** 2)
    mid = floor_clearance + 0.5 * height
    hub = trimesh.creation.cylinder(radius=hub_radius, height=height, sections=sections)
    hub.apply_translation((0.0, 0.0, mid))
    parts = [hub]
    for k in range(blades):
        plate = box_mesh((0.5 * hub_radius, -0.5 * chord, -0.5 * thickness), (reach, 0.5 * chord, 0.5 * thickness))
        plate.apply_transform(trimesh.transformations.rotation_matrix(pitch, (1, 0, 0)))
        plate.apply_translation((0.0, 0.0, mid))
        plate.apply_transform(trimesh.transformations.rotation_matrix(2.0 * math.pi * k / blades, (0, 0, 1)))
        parts.append(plate)
    return trimesh.util.concatenate(parts)


def winding_number(mesh: ImpellerMesh, points: np.ndarray) -> np.ndarray:
    """Generalised winding number (N,) of a closed mesh at points (N, 3) [m] (Jacobson et al. 2013):
    the triangles' solid angles over 4 pi; >= 1 inside (overlapping components add up), 0 outside."""
    p = np.asarray(points, dtype=np.float64)
    total = np.zeros(len(p))
    for tri in mesh.vertices[mesh.triangles]:
        a, b, c = (tri[k] - p for k in range(3))
        la, lb, lc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
        det = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", b, c) * la \
            + np.einsum("ij,ij->i", c, a) * lb
        total += 2.0 * np.arctan2(det, den)
    return total / (4.0 * math.pi)


def distance(mesh: ImpellerMesh, points: np.ndarray) -> np.ndarray:
    """Distance (N,) [m] from points (N, 3) [m] to the mesh's surface, 0 inside a closed mesh."""
    import trimesh

    p = np.asarray(points, dtype=np.float64)
    best = np.full(len(p), np.inf)
    for tri in mesh.vertices[mesh.triangles]:
        q = trimesh.triangles.closest_point(np.broadcast_to(tri, (len(p), 3, 3)), p)
        best = np.minimum(best, np.linalg.norm(p - q, axis=1))
    if mesh.closed and len(p):
        best[winding_number(mesh, p) > 0.5] = 0.0
    return best
