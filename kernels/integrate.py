"""Time integration: semi-implicit (symplectic) Euler, plus the per-step guards.

v += (F/m + g) dt; omega += T/I dt; x += v dt (the new velocity). It is symplectic for the
conservative part, needs one force evaluation per step and is what most DEM codes use at
dt ~ t_c/20; velocity Verlet would cost the same here but buys nothing with velocity-dependent
damping and Coulomb friction.
"""
import taichi as ti

from . import status as st


@ti.kernel
def integrate(x: ti.template(), v: ti.template(), omega: ti.template(), force: ti.template(),
              torque: ti.template(), inv_mass: ti.template(), inv_inertia: ti.template(),
              x_ref: ti.template(), status: ti.template(), domain_lo: ti.template(), domain_hi: ti.template(),
              gx: float, gy: float, gz: float, dt: float, half_skin: float, shell_radius: float,
              speed_limit: float, shell: ti.template(), guards: ti.template()):
    """Advance every particle by dt and flag: NaN/inf, leaving the domain or the shell, a speed
    above speed_limit [m/s] (those only with `guards`), and a neighbour rebuild due."""
    status[st.FLAGS] = status[st.FLAGS] & ~st.REBUILD_DUE
    g = ti.Vector([gx, gy, gz])
    for i in x:
        v_i = v[i] + (force[i] * inv_mass[i] + g) * dt
        w_i = omega[i] + torque[i] * inv_inertia[i] * dt
        p = x[i] + v_i * dt
        v[i] = v_i
        omega[i] = w_i
        x[i] = p
        if (p - x_ref[i]).norm_sqr() > half_skin * half_skin:
            ti.atomic_or(status[st.FLAGS], st.REBUILD_DUE)
        if ti.static(guards):
            finite = not (ti.math.isnan(p).any() or ti.math.isinf(p).any() or ti.math.isnan(v_i).any()
                          or ti.math.isinf(v_i).any() or ti.math.isnan(w_i).any() or ti.math.isinf(w_i).any())
            inside = (p >= domain_lo[None]).all() and (p <= domain_hi[None]).all()
            if ti.static(shell):
                inside = inside and p[0] * p[0] + p[1] * p[1] <= shell_radius * shell_radius
            if not finite:
                ti.atomic_or(status[st.FLAGS], st.NON_FINITE)
                ti.atomic_min(status[st.PARTICLE], i)
            elif not inside:
                ti.atomic_or(status[st.FLAGS], st.OUTSIDE)
                ti.atomic_min(status[st.PARTICLE], i)
            elif v_i.norm_sqr() > speed_limit * speed_limit:
                ti.atomic_or(status[st.FLAGS], st.SPEED)
                ti.atomic_min(status[st.PARTICLE], i)
