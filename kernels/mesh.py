"""Sphere-triangle-mesh contact for a rotating mesh impeller (Taichi).

The mesh (mixerlab.model.mesh.ImpellerMesh) is in the impeller's body frame [m]; the impeller is at
angle a about +z and turns at `spin` [rad/s], so its point q moves at spin * (-q_y, q_x, 0).
A sphere meeting several triangles of a flat or convex patch feels one contact (Voronoi tests: a
face contact counts; an edge contact only when the centre is outside the neighbour's face region,
and only from the edge's owner triangle; a vertex contact only when the centre is in the vertex's
normal cone, and only from its owner). Concave features give one contact per face touched. The
tests are loosened by the mesh tolerance (no gaps between regions), and contacts of one particle
whose points lie within MERGE * r are one contact (no double count inside the loosened bands).
Contacts use the contact law with m_eff = m like the analytic walls (kernels/walls.py); tangential
springs (world frame, as s.xi_wall) live in MeshSlots (engine/fields.py) matched by contact point, so
a sphere sliding from one triangle onto the next keeps its spring. The mesh's fields are MeshModel's.
"""
import taichi as ti

from .law import spring_dashpot

FACE, EDGE, VERTEX = 0, 1, 4  # feature codes: FACE, EDGE + k (edge k: vertex k -> k+1), VERTEX + k
BAND = 1e-5  # within BAND x its longest edge of a triangle's boundary, a point is on the boundary
MERGE = 0.05  # contacts of one particle closer than MERGE * r (and 8 mesh tolerances) are one contact
NONE, FRONT, BACK = 0, 1, 2
@ti.func
def _segment(p, s, e, k, band):
    """Closest point to p of edge k (s -> e), and its feature: a vertex within band of an end."""
    se = e - s
    length2 = se.norm_sqr()
    t = ti.min(ti.max((p - s).dot(se) / length2, 0.0), 1.0)
    length = ti.sqrt(length2)
    feature = EDGE + k
    if t * length <= band:
        feature = VERTEX + k
    elif (1.0 - t) * length <= band:
        feature = VERTEX + (k + 1) % 3
    return s + t * se, feature


@ti.func
def closest_on_triangle(p, a, b, c):
    """Closest point of triangle abc to p and its feature: 0 face, 1..3 edge k = feature - 1 (vertex k
    -> k+1), 4..6 vertex k = feature - 4. Ericson's region tests (Real-Time Collision Detection
    5.1.5). A point within band = BAND x the longest edge of the boundary is classed as on it: a
    projection inside the triangle that near an edge is an edge (near two edges: their vertex), so
    two triangles of a flat patch never both say face; an edge point that near an end is a vertex.
    The point returned is the exact closest point either way."""
    ab, ac, bc = b - a, c - a, c - b
    l_ab, l_bc, l_ca = ab.norm(), bc.norm(), ac.norm()
    band = BAND * ti.max(l_ab, ti.max(l_bc, l_ca))
    ap, bp, cp = p - a, p - b, p - c
    d1, d2, d3, d4, d5, d6 = ab.dot(ap), ac.dot(ap), ab.dot(bp), ac.dot(bp), ab.dot(cp), ac.dot(cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    q = a
    feature = VERTEX
    if d1 <= 0 and d2 <= 0:
        pass
    elif d3 >= 0 and d4 <= d3:
        q, feature = b, VERTEX + 1
    elif vc <= 0 and d1 >= 0 and d3 <= 0:
        q, feature = _segment(p, a, b, 0, band)
    elif d6 >= 0 and d5 <= d6:
        q, feature = c, VERTEX + 2
    elif vb <= 0 and d2 >= 0 and d6 <= 0:
        q, feature = _segment(p, c, a, 2, band)
    elif va <= 0 and d4 - d3 >= 0 and d5 - d6 >= 0:
        q, feature = _segment(p, b, c, 1, band)
    else:
        area2 = ti.max(va + vb + vc, 1e-30)  # |ab x ac|^2
        root = ti.sqrt(area2)
        s = ti.Vector([vc / (root * l_ab), va / (root * l_bc), vb / (root * l_ca)])  # to each edge's line
        normal = ab.cross(ac)
        q = p - (ap.dot(normal) / normal.norm_sqr()) * normal  # the projection: in-plane exact
        feature = FACE
        near = 0
        nearest = 0
        farthest = 0
        for k in ti.static(range(3)):
            if s[k] <= band:
                near += 1
            if s[k] < s[nearest]:
                nearest = k
            if s[k] > s[farthest]:
                farthest = k
        if near >= 2:  # the vertex shared by the two near edges: opposite the far one
            feature = VERTEX + (farthest + 2) % 3
        elif near == 1:
            _, feature = _segment(p, _pick(a, b, c, nearest), _pick(a, b, c, (nearest + 1) % 3), nearest, band)
    return q, feature


@ti.func
def _pick(a, b, c, k):
    """Vertex k of triangle abc."""
    v = a
    if k == 1:
        v = b
    elif k == 2:
        v = c
    return v


@ti.func
def _contact(t, x, r, mesh: ti.template()):
    """Triangle t against the sphere (body-frame centre x, radius r): (kind NONE, FRONT or BACK,
    overlap [m], unit normal towards the sphere, contact point on t), body frame."""
    eps = mesh.eps[None]
    tri = mesh.triangles[t]
    q, feature = closest_on_triangle(x, mesh.vertices[tri[0]], mesh.vertices[tri[1]], mesh.vertices[tri[2]])
    d = x - q
    dist = d.norm()
    n = mesh.normals[t]
    h = d.dot(n)
    kind = NONE
    delta = r - dist
    if dist < r:
        if feature == FACE:
            kind = FRONT
            if h < 0:
                if ti.static(mesh.closed):
                    kind = BACK  # the centre is inside: out through this face
                    delta = r + dist
                else:
                    n = -n
        else:
            ok = True
            if feature < VERTEX:
                k = feature - EDGE
                ok = mesh.edge_owner[t][k] == t and (mesh.neighbours[t][k] < 0 or d.dot(mesh.perp[t, k]) <= eps)
            else:
                v = tri[feature - VERTEX]
                ok = mesh.vertex_owner[v] == t
                if ok:
                    for j in range(mesh.vertex_start[v], mesh.vertex_start[v + 1]):
                        if d.dot(mesh.vertex_dirs[j]) > eps:
                            ok = False
            if ti.static(mesh.closed):
                ok = ok and h >= -eps  # behind this triangle: its faces answer
            if ok:
                kind = FRONT
                if dist > eps:
                    n = d / dist
    return kind, delta, n, q


@ti.func
def _row(mat, j: ti.template()):
    return ti.Vector([mat[j, 0], mat[j, 1], mat[j, 2]])


@ti.func
def _insert(deltas, normals, points, count, dropped, delta, n, q, merge2):
    """Add a contact to a particle's list: merged into one within sqrt(merge2) (the deeper kept), else
    appended; a full list drops its shallowest contact (counted in `dropped`)."""
    m = ti.static(deltas.n)
    same = -1
    smallest = 0
    for j in ti.static(range(m)):
        if same < 0 and j < count and (_row(points, j) - q).norm_sqr() < merge2:
            same = j
        if deltas[j] < deltas[smallest]:
            smallest = j
    target = -1
    if same >= 0:
        if delta > deltas[same]:
            target = same
    elif count < m:
        target = count
        count += 1
    else:
        dropped += 1
        if delta > deltas[smallest]:
            target = smallest
    for j in ti.static(range(m)):
        if j == target:
            deltas[j] = delta
            for a in ti.static(range(3)):
                normals[j, a] = n[a]
                points[j, a] = q[a]
    return deltas, normals, points, count, dropped


@ti.func
def _body(v, c, s):
    return ti.Vector([v[0] * c + v[1] * s, -v[0] * s + v[1] * c, v[2]])


@ti.func
def _world(v, c, s):
    return ti.Vector([v[0] * c - v[1] * s, v[0] * s + v[1] * c, v[2]])


@ti.func
def mesh_sum(i, p, v, omega, r, root_m, k_n, b_n, k_t, b_t, mu, dt, friction: ti.template(), spin, cos_a, sin_a,
             mesh: ti.template(), hist: ti.template()):
    """(force [N], torque [N m], largest overlap / (2 r), power f . wall_v [W], impeller moment
    (q x f)_z [N m]) on particle i (centre p [m], velocity v [m/s], angular velocity omega [rad/s],
    radius r <= the grid's margin [m], root_m = sqrt(mass)) from the mesh impeller at the angle of
    cosine cos_a and sine sin_a, turning at spin [rad/s]; material k_n, b_n, k_t, b_t, mu as for
    spring_dashpot, dt [s]. q is the contact point on the mesh, f the force on the particle, as in
    wall_sum. Triangles come from the one grid cell holding the centre, in increasing index; a
    centre inside a closed mesh within r of a face leaves through the nearest such face, deeper it
    feels nothing from the mesh. hist (engine.fields.MeshSlots) keeps the springs (with friction) and the count
    of dropped contacts."""
    m = ti.static(hist.slots)
    x = _body(p, cos_a, sin_a)
    merge2 = ti.max(MERGE * r, 8.0 * mesh.eps[None]) ** 2
    deltas = ti.Vector([0.0] * m)
    normals = ti.Matrix([[0.0] * 3] * m)
    points = ti.Matrix([[0.0] * 3] * m)
    count = 0
    dropped = 0
    back_delta = 0.0
    back_n = ti.Vector([0.0, 0.0, 1.0])
    back_q = x
    cell = ti.cast(ti.floor((x - mesh.origin[None]) * mesh.inv_cell[None]), ti.i32)
    dims = mesh.dims[None]
    if (cell >= 0).all() and (cell < dims).all():
        c = (cell[0] * dims[1] + cell[1]) * dims[2] + cell[2]
        for k in range(mesh.cell_start[c], mesh.cell_start[c + 1]):
            kind, delta, n, q = _contact(mesh.cell_items[k], x, r, mesh)
            if kind == FRONT:
                deltas, normals, points, count, dropped = _insert(deltas, normals, points, count, dropped, delta, n, q, merge2)
            elif kind == BACK and (back_delta == 0 or delta < back_delta):  # the nearest face from inside
                back_delta, back_n, back_q = delta, n, q
    if count == 0 and back_delta > 0:
        deltas, normals, points, count, dropped = _insert(deltas, normals, points, count, dropped, back_delta, back_n,
                                                          back_q, merge2)
    slot_of = ti.Vector([-1] * m)
    if ti.static(friction):
        busy = count > 0  # contacts now, or slots to clear: most particles are far from the mesh
        for s in ti.static(range(m)):
            busy = busy or hist.active[i, s] != 0
        if busy:
            slot_of = _match(i, points, count, r, hist)
    f_i = ti.Vector([0.0, 0.0, 0.0])
    t_i = ti.Vector([0.0, 0.0, 0.0])
    worst = 0.0
    power = 0.0
    moment = 0.0
    for j in ti.static(range(m)):
        if j < count:
            n = _world(_row(normals, j), cos_a, sin_a)
            q = _world(_row(points, j), cos_a, sin_a)
            wall_v = spin * ti.Vector([-q[1], q[0], 0.0])
            v_rel = v - r * omega.cross(n) - wall_v
            xi = ti.Vector([0.0, 0.0, 0.0])
            if ti.static(friction):
                xi = hist.xi[i, slot_of[j]]
            f, xi = spring_dashpot(n, deltas[j], v_rel, root_m, xi, k_n, b_n, k_t, b_t, mu, dt, friction)
            if ti.static(friction):
                hist.xi[i, slot_of[j]] = xi
                hist.point[i, slot_of[j]] = _row(points, j)
            f_i += f
            t_i -= r * n.cross(f)
            worst = ti.max(worst, deltas[j] / (2.0 * r))
            power += f.dot(wall_v)
            moment += q[0] * f[1] - q[1] * f[0]
    if dropped > 0:
        hist.dropped[i] += dropped
    return f_i, t_i, worst, power, moment


@ti.func
def _match(i, points, count, r, hist: ti.template()):
    """Slot of each of particle i's contacts: the active slot whose stored point is nearest (within r),
    taken greedily in contact order, else a free slot (its spring zeroed); slots left over are cleared."""
    m = ti.static(hist.slots)
    slot_of = ti.Vector([-1] * m)
    taken = ti.Vector([0] * m)
    for j in ti.static(range(m)):
        if j < count:
            best = -1
            best_d2 = r * r
            for s in ti.static(range(m)):
                if hist.active[i, s] == 1 and taken[s] == 0:
                    d2 = (hist.point[i, s] - _row(points, j)).norm_sqr()
                    if d2 < best_d2:
                        best, best_d2 = s, d2
            if best >= 0:
                slot_of[j] = best
                taken[best] = 1
    for j in ti.static(range(m)):
        if j < count and slot_of[j] < 0:
            free = -1
            for s in ti.static(range(m)):
                if free < 0 and taken[s] == 0:
                    free = s
            slot_of[j] = free
            taken[free] = 1
            hist.xi[i, free] = ti.Vector([0.0, 0.0, 0.0])
    for s in ti.static(range(m)):
        hist.active[i, s] = taken[s]
        if taken[s] == 0:
            hist.xi[i, s] = ti.Vector([0.0, 0.0, 0.0])
    return slot_of
