"""Binary impacts against the linear spring-dashpot's analytic solution and impulse theory."""
import math

import numpy as np
import pytest

from mixerlab import Material, Scene, Simulator

R = 0.00075  # particle radius [m]
RHO = 2500.0
MASS = RHO * 4.0 / 3.0 * math.pi * R**3


def _collide(scene, overlap_of, steps):
    """Run step by step; return (overlaps per step, frames) for contact-time interpolation."""
    sim = Simulator(scene)
    overlaps, frames = [overlap_of(sim.frame())], [sim.frame()]
    for _ in range(steps):
        sim.step(1)
        frames.append(sim.frame())
        overlaps.append(overlap_of(frames[-1]))
    return sim, np.array(overlaps), frames


def _contact_time(overlaps, dt):
    """Duration with overlap > 0, with both crossings of zero interpolated linearly between steps."""
    inside = np.flatnonzero(overlaps > 0)
    a, b = inside[0], inside[-1]
    t_in = (a - 1) + (-overlaps[a - 1]) / (overlaps[a] - overlaps[a - 1])
    t_out = b + overlaps[b] / (overlaps[b] - overlaps[b + 1])
    return (t_out - t_in) * dt


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_head_on_sphere_sphere(precision):
    """e = 0.9 at 1 m/s closing speed, at the default dt = t_c/20.

    Where in a step the contact begins (its phase) changes one impact's restitution by about
    +-0.5 % (measured 0.899 to 0.908), so eight impacts spread evenly over one step's travel are
    averaged: the mean is within 0.5 % of e and each within 1.2 %. Each contact time is within 1 %
    of t_c (the two zero crossings interpolated linearly between steps).
    """
    material = Material(restitution=0.9, friction=0.0)
    t_c = material.collision_time(MASS / 2)
    dt = 0.05 * t_c
    gaps = (np.arange(8) + 0.5) / 8 * 1.0 * dt  # [m]: at 1 m/s a gap of dt metres is one step's travel
    # the eight pairs in one scene (one build), 10 radii apart: they never meet
    x = [[x0 + dx, 10 * R * k, 0] for k, gap in enumerate(gaps) for x0, dx in ((0.0, 0.0), (2 * R + gap, 0.0))]
    v = [[0.5, 0, 0], [-0.5, 0, 0]] * len(gaps)
    scene = Scene.from_arrays(x, velocities=v, radii=R, floor=False, gravity=(0, 0, 0), particle_particle=material)

    def overlaps_of(f):
        return 2 * R - np.linalg.norm(f.x[1::2] - f.x[0::2], axis=1)

    sim, overlaps, frames = _collide(scene, overlaps_of, 60)
    assert sim.t_c == pytest.approx(t_c) and sim.dt == pytest.approx(dt)
    restitutions = frames[-1].v[1::2, 0] - frames[-1].v[0::2, 0]
    for k in range(len(gaps)):
        assert _contact_time(overlaps[:, k], sim.dt) == pytest.approx(t_c, rel=0.01)
    assert np.mean(restitutions) == pytest.approx(0.9, rel=0.005)
    assert np.allclose(restitutions, 0.9, rtol=0.012)


@pytest.mark.slow
def test_sphere_floor_impact():
    """Normal impact on the floor at 1 m/s: e within 0.5 %, contact time within 1 % of t_c(m_eff = m)."""
    wall = Material(restitution=0.9, friction=0.4)
    scene = Scene.from_arrays([[0, 0, R + 1e-5]], velocities=[[0, 0, -1.0]], radii=R, floor=True,
                              gravity=(0, 0, 0), particle_wall=wall)
    sim, overlaps, frames = _collide(scene, lambda f: R - f.x[0, 2], 80)
    assert frames[-1].v[0, 2] == pytest.approx(0.9, rel=0.005)
    assert _contact_time(overlaps, sim.dt) == pytest.approx(wall.collision_time(MASS), rel=0.01)
    assert np.abs(frames[-1].omega).max() == 0.0  # a normal impact makes no spin


def test_oblique_impact_gross_sliding():
    """v_t = 1 m/s, v_n = 0.1 m/s, mu = 0.4: sliding throughout, so impulse theory holds:
    dv_t = mu (1 + e) v_n and d(omega r) = 5/2 dv_t, within 2 % (e itself is within 0.5 %)."""
    e, mu, vn = 0.9, 0.4, 0.1
    scene = Scene.from_arrays([[0, 0, R + 1e-6]], velocities=[[1.0, 0, -vn]], radii=R, floor=True,
                              gravity=(0, 0, 0), particle_wall=Material(restitution=e, friction=mu))
    sim = Simulator(scene)
    sim.step(120)
    f = sim.frame()
    assert f.x[0, 2] > R  # left the floor
    dv_t = 1.0 - f.v[0, 0]
    expected = mu * (1 + e) * vn
    assert dv_t == pytest.approx(expected, rel=0.02)
    # spin about -y for motion along +x on a floor below: omega_y r = +5/2 dv_t
    assert f.omega[0, 1] * R == pytest.approx(2.5 * expected, rel=0.02)


def _incline(theta_deg, mu):
    theta = math.radians(theta_deg)
    g = 9.81
    wall = Material(restitution=0.9, friction=mu)
    z0 = R - MASS * g * math.cos(theta) / wall.k_n  # start at the static overlap
    scene = Scene.from_arrays([[0, 0, z0]], radii=R, floor=True, particle_wall=wall,
                              gravity=(g * math.sin(theta), 0, -g * math.cos(theta)))
    sim = Simulator(scene)
    t, vx, spin = [], [], []
    for _ in range(40):
        sim.step(100)
        f = sim.frame()
        t.append(sim.t)
        vx.append(f.v[0, 0])
        spin.append(f.omega[0, 1] * R)
    slope = np.polyfit(t[5:], vx[5:], 1)[0]  # skip the first ms while the spring loads up
    return slope, np.array(vx), np.array(spin), theta, g


def test_incline_rolls_without_slipping():
    """tan(theta) < 7/2 mu: a = 5/7 g sin(theta) within 2 %, contact point at rest (v = omega r)."""
    a, vx, spin, theta, g = _incline(20.0, 0.4)
    assert a == pytest.approx(5.0 / 7.0 * g * math.sin(theta), rel=0.02)
    assert np.allclose(vx[-1], spin[-1], rtol=0.02)


@pytest.mark.slow
def test_incline_slides():
    """tan(theta) > 7/2 mu: a = g (sin(theta) - mu cos(theta)) within 2 %, and it slips."""
    a, vx, spin, theta, g = _incline(60.0, 0.4)
    assert a == pytest.approx(g * (math.sin(theta) - 0.4 * math.cos(theta)), rel=0.02)
    assert vx[-1] > 1.2 * spin[-1]


@pytest.mark.slow
@pytest.mark.parametrize("damping, want, rel", [("clamped", 0.9, 5e-4), ("dashpot", 0.902026, 5e-4)])
def test_measured_restitution_of_the_damping_conventions(damping, want, rel):
    """Head-on at a converged dt (9e-8 s, float64): "clamped" rebounds with the asked e = 0.9 to
    0.05 %; "dashpot" with the clamped law's analytic 0.90203 (the force never pulls)."""
    r = 0.00075
    material = Material(restitution=0.9, friction=0.0, damping=damping)
    scene = Scene.from_arrays([[0, 0, 0], [2 * r + 1e-7, 0, 0]], [[0.5, 0, 0], [-0.5, 0, 0]], radii=r, floor=False,
                              gravity=(0, 0, 0), particle_particle=material, dt=9e-8)
    sim = Simulator(scene, precision="float64")
    sim.step(int(1.2 * sim.t_c / sim.dt) + 10)
    v = sim.frame().v
    assert (v[1, 0] - v[0, 0]) / 1.0 == pytest.approx(want, rel=rel)
