"""The contact law: linear spring-dashpot normal force, Cundall-Strack Coulomb-limited tangential spring.

One pure function serves particle-particle and particle-wall contacts.
"""
import taichi as ti


@ti.func
def spring_dashpot(n, delta, v_rel, root_m, xi, k_n, b_n, k_t, b_t, mu, dt, friction: ti.template()):
    """Force on a particle from one contact, and the contact's new tangential spring.

    n: unit normal pointing from the partner to the particle; delta: overlap [m] (> 0);
    v_rel: particle velocity relative to the partner at the contact point [m/s];
    root_m: sqrt of the effective mass m_eff [kg^0.5]; xi: stored tangential displacement [m]
    (ignored without friction); k_n, k_t [N/m]; b_n = 2 zeta_n sqrt(k_n), b_t = 2 zeta_t sqrt(k_t)
    [(N/m)^0.5] with zeta the damping ratios; mu: Coulomb friction; dt [s].
    F_n = max(k_n delta - c_n v_n, 0), c_n = 2 zeta_n sqrt(m_eff k_n) = b_n root_m (never attractive).
    xi is projected into the current tangent plane, advanced by v_t dt; F_t = -(k_t xi + c_t v_t)
    is capped at mu F_n, and when it slides xi is reset to the Coulomb limit.
    Returns (force [N], xi [m]).
    """
    v_n = v_rel.dot(n)
    f_n = ti.max(k_n * delta - b_n * root_m * v_n, 0.0)
    force = f_n * n
    xi_new = ti.Vector([0.0, 0.0, 0.0])
    if ti.static(friction):
        v_t = v_rel - v_n * n
        xi_new = xi - xi.dot(n) * n + v_t * dt
        c_t = b_t * root_m
        f_t = -k_t * xi_new - c_t * v_t
        f_max = mu * f_n
        f_t2 = f_t.norm_sqr()
        if f_t2 > f_max * f_max:
            f_t *= f_max / ti.sqrt(f_t2)
            xi_new = -(f_t + c_t * v_t) / k_t
        force += f_t
    return force, xi_new
