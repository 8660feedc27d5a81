"""Time integration: semi-implicit (symplectic) Euler, plus the per-step guards.

v += (F/m + g) dt; omega += T/I dt; x += v dt (the new velocity). It is symplectic for the
conservative part, needs one force evaluation per step and is what most DEM codes use at
dt ~ t_c/20; velocity Verlet would cost the same here but buys nothing with velocity-dependent
damping and Coulomb friction.
"""
import taichi as ti

from . import status as st
from .walls import SHELL_RADIUS


@ti.func
def advance(i, m: ti.template(), s: ti.template(), dt, speed_limit):
    """Advance particle i by dt [s] under s.force, s.torque and gravity m.gravity [m/s^2]; flag a
    neighbour rebuild due (moved more than half the skin m.skin since s.x_ref) and, with m.guards:
    NaN/inf, leaving the domain or the shell, a speed above speed_limit [m/s]."""
    v_i = s.v[i] + (s.force[i] * m.inv_mass[i] + m.gravity[None]) * dt
    w_i = s.omega[i] + s.torque[i] * m.inv_inertia[i] * dt
    p = s.x[i] + v_i * dt
    s.v[i] = v_i
    s.omega[i] = w_i
    s.x[i] = p
    half_skin = 0.5 * m.skin[None]
    if (p - s.x_ref[i]).norm_sqr() > half_skin * half_skin:
        ti.atomic_or(s.status[st.FLAGS], st.REBUILD_DUE)
    if ti.static(m.guards):
        inside = (p >= m.domain_lo[None]).all() and (p <= m.domain_hi[None]).all()
        if ti.static(m.walls.shell):
            r = m.wall[None][SHELL_RADIUS]
            inside = inside and p[0] * p[0] + p[1] * p[1] <= r * r
        v2 = v_i.norm_sqr()
        if not (inside and v2 <= speed_limit * speed_limit and w_i.norm_sqr() < 1e30):  # NaN fails these too
            finite = not (ti.math.isnan(p).any() or ti.math.isinf(p).any() or ti.math.isnan(v_i).any()
                          or ti.math.isinf(v_i).any() or ti.math.isnan(w_i).any() or ti.math.isinf(w_i).any())
            if not finite:
                ti.atomic_or(s.status[st.FLAGS], st.NON_FINITE)
                ti.atomic_min(s.status[st.PARTICLE], i)
            elif not inside:
                ti.atomic_or(s.status[st.FLAGS], st.OUTSIDE)
                ti.atomic_min(s.status[st.PARTICLE], i)
            elif v2 > speed_limit * speed_limit:
                ti.atomic_or(s.status[st.FLAGS], st.SPEED)
                ti.atomic_min(s.status[st.PARTICLE], i)
