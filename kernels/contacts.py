"""Particle-particle contact forces, gathered: each particle sums its own contacts and writes only
its own force and torque (no atomics on floats, so runs are bit-identical at any thread count).

Per particle fields: x, v, omega (N, 3) [m, m/s, rad/s]; radius (N,) [m]; mass (N,) [kg];
force, torque (N, 3) [N, N m] (overwritten). Lists as in neighbours.py; status as in status.py;
max_overlap (0-d) running maximum of overlap / (r_i + r_j) (the host resets it); a contact beyond
overlap_limit flags OVERLAP.
"""
import taichi as ti

from . import status as st
from .law import spring_dashpot


@ti.kernel
def pair_forces(x: ti.template(), v: ti.template(), omega: ti.template(), radius: ti.template(),
                mass: ti.template(), nbr: ti.template(), nbr_n: ti.template(), xi: ti.template(),
                force: ti.template(), torque: ti.template(), status: ti.template(),
                max_overlap: ti.template(), cur: int, overlap_limit: float, k_n: float, zeta_n: float, k_t: float,
                zeta_t: float, mu: float, dt: float, friction: ti.template(), guards: ti.template()):
    """Force and torque on each particle from its touching neighbours; opened contacts drop xi."""
    status[st.CONTACTS] = 0
    for i in x:
        f_i = ti.Vector([0.0, 0.0, 0.0])
        t_i = ti.Vector([0.0, 0.0, 0.0])
        worst = 0.0
        touching = 0
        for a in range(nbr_n[cur, i]):
            j = nbr[cur, i, a]
            d = x[i] - x[j]
            reach = radius[i] + radius[j]
            dist2 = d.norm_sqr()
            if dist2 < reach * reach:
                dist = ti.sqrt(dist2)
                n = ti.Vector([0.0, 0.0, 1.0])
                if dist > 0:
                    n = d / dist
                delta = reach - dist
                v_rel = v[i] - v[j] - (radius[i] * omega[i] + radius[j] * omega[j]).cross(n)
                m_eff = mass[i] * mass[j] / (mass[i] + mass[j])
                h = ti.Vector([0.0, 0.0, 0.0])
                if ti.static(friction):
                    h = xi[cur, i, a]
                f, h = spring_dashpot(n, delta, v_rel, m_eff, h, k_n, zeta_n, k_t, zeta_t, mu, dt, friction)
                if ti.static(friction):
                    xi[cur, i, a] = h
                f_i += f
                t_i -= radius[i] * n.cross(f)
                worst = ti.max(worst, delta / reach)
                touching += 1
            elif ti.static(friction):
                xi[cur, i, a] = ti.Vector([0.0, 0.0, 0.0])
        force[i] = f_i
        torque[i] = t_i
        ti.atomic_max(max_overlap[None], worst)
        ti.atomic_add(status[st.CONTACTS], touching)
        if ti.static(guards):
            if worst > overlap_limit:
                ti.atomic_or(status[st.FLAGS], st.OVERLAP)
                ti.atomic_min(status[st.PARTICLE], i)
