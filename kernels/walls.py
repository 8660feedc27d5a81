"""Boundary forces, analytic: floor plane z = 0, cylindrical shell r = R, blade plates, disc.

Exact closest points, no meshes. The impeller turns at `spin` [rad/s] about +z and sits at
`angle` [rad]; a wall point q moves at spin * (-q_y, q_x, 0). Wall contacts use the contact law
with m_eff = m and keep their own tangential spring per wall slot in xi_wall (N, W, 3):
slot 0 floor, 1 shell, 2 lid (plane z = lid_height), 3 + k blade plate k (plates = 0 without a blade; full plates span the
diameter, so they sit pi/plates apart, half plates 2 pi/plates apart). Branches for absent walls are compiled out.
"""
import math

import taichi as ti

from . import status as st
from .law import spring_dashpot

NONE, BLADE, DISC = 0, 1, 2


@ti.func
def blade_contact(p, r, angle, lo, tip, half_thick, z0, z1):
    """Closest point of one blade plate to a sphere (centre p, radius r) in world coordinates.

    The plate spans `lo..tip` along its axis at `angle`, +-half_thick across it, z0..z1 in height.
    Returns (overlap [m], unit normal from the plate to the sphere, contact point on the plate).
    A centre inside the plate is pushed out through the nearest face.
    """
    c, s = ti.cos(angle), ti.sin(angle)
    q = ti.Vector([p[0] * c + p[1] * s, -p[0] * s + p[1] * c, p[2]])  # plate frame
    box_lo = ti.Vector([lo, -half_thick, z0])
    box_hi = ti.Vector([tip, half_thick, z1])
    closest = ti.min(ti.max(q, box_lo), box_hi)
    d = q - closest
    dist2 = d.norm_sqr()
    delta = 0.0
    n_local = ti.Vector([0.0, 0.0, 1.0])
    if dist2 > 0:
        dist = ti.sqrt(dist2)
        delta = r - dist
        n_local = d / dist
    else:  # centre inside: leave through the face of least depth
        depth_lo = q - box_lo
        depth_hi = box_hi - q
        best = depth_lo[0]
        axis = 0
        sign = -1.0
        for a in ti.static(range(3)):
            if depth_lo[a] < best:
                best = depth_lo[a]
                axis = a
                sign = -1.0
            if depth_hi[a] < best:
                best = depth_hi[a]
                axis = a
                sign = 1.0
        n_local = ti.Vector([0.0, 0.0, 0.0])
        n_local[axis] = sign
        closest = q + best * n_local
        delta = r + best
    n = ti.Vector([n_local[0] * c - n_local[1] * s, n_local[0] * s + n_local[1] * c, n_local[2]])
    point = ti.Vector([closest[0] * c - closest[1] * s, closest[0] * s + closest[1] * c, closest[2]])
    return delta, n, point


@ti.kernel
def wall_forces(x: ti.template(), v: ti.template(), omega: ti.template(), radius: ti.template(),
                mass: ti.template(), xi_wall: ti.template(), force: ti.template(), torque: ti.template(),
                max_overlap: ti.template(), status: ti.template(), impeller_work: ti.template(),
                overlap_limit: float, k_n: float, zeta_n: float, k_t: float, zeta_t: float, mu: float, dt: float,
                spin: float, angle: float, shell_radius: float, lid_height: float, disc_radius: float,
                blade_lo: float, blade_tip: float, blade_half_thick: float, blade_z0: float, blade_z1: float,
                floor: ti.template(), shell: ti.template(), lid: ti.template(), impeller: ti.template(), plates: ti.template(),
                full_plates: ti.template(), friction: ti.template(), guards: ti.template()):
    """Add the wall forces and torques to force/torque (each particle writes only its own), and the
    work the impeller does on the particles in this step, sum of F . v_wall dt [J], to impeller_work
    (a float64 0-d field; a diagnostic only, so its summation order does not matter)."""
    for i in x:
        p = x[i]
        r = radius[i]
        m = mass[i]
        f_i = ti.Vector([0.0, 0.0, 0.0])
        t_i = ti.Vector([0.0, 0.0, 0.0])
        worst = 0.0
        power = 0.0
        for slot in ti.static(range(3 + plates)):
            delta = 0.0
            n = ti.Vector([0.0, 0.0, 1.0])
            wall_v = ti.Vector([0.0, 0.0, 0.0])
            active = False
            if ti.static(slot == 0 and floor):
                active = True
                delta = r - p[2]
                if ti.static(impeller == DISC):
                    if p[0] * p[0] + p[1] * p[1] < disc_radius * disc_radius:
                        wall_v = spin * ti.Vector([-p[1], p[0], 0.0])
            if ti.static(slot == 1 and shell):
                active = True
                rxy = ti.sqrt(p[0] * p[0] + p[1] * p[1])
                delta = rxy + r - shell_radius
                if rxy > 0:
                    n = ti.Vector([-p[0] / rxy, -p[1] / rxy, 0.0])
            if ti.static(slot == 2 and lid):
                active = True
                delta = p[2] + r - lid_height
                n = ti.Vector([0.0, 0.0, -1.0])
            if ti.static(slot >= 3 and impeller == BLADE):
                active = True
                plate_angle = angle + ti.static((slot - 3) * (1.0 if full_plates else 2.0) * math.pi / plates)
                delta, n, point = blade_contact(p, r, plate_angle, blade_lo, blade_tip, blade_half_thick,
                                                blade_z0, blade_z1)
                wall_v = spin * ti.Vector([-point[1], point[0], 0.0])
            if ti.static((slot == 0 and floor) or (slot == 1 and shell) or (slot == 2 and lid) or slot >= 3):
                if active and delta > 0:
                    v_rel = v[i] - r * omega[i].cross(n) - wall_v
                    h = ti.Vector([0.0, 0.0, 0.0])
                    if ti.static(friction):
                        h = xi_wall[i, slot]
                    f, h = spring_dashpot(n, delta, v_rel, m, h, k_n, zeta_n, k_t, zeta_t, mu, dt, friction)
                    if ti.static(friction):
                        xi_wall[i, slot] = h
                    f_i += f
                    t_i -= r * n.cross(f)
                    worst = ti.max(worst, delta / (2.0 * r))
                    if ti.static(impeller != NONE):
                        power += f.dot(wall_v)
                elif ti.static(friction):
                    xi_wall[i, slot] = ti.Vector([0.0, 0.0, 0.0])
        force[i] += f_i
        torque[i] += t_i
        ti.atomic_max(max_overlap[None], worst)
        if ti.static(impeller != NONE):
            if power != 0.0:
                ti.atomic_add(impeller_work[None], ti.cast(power * dt, ti.f64))
        if ti.static(guards):
            if worst > overlap_limit:
                ti.atomic_or(status[st.FLAGS], st.OVERLAP)
                ti.atomic_min(status[st.PARTICLE], i)
