"""Moving walls: the disc carries a particle round, the blade pushes one ahead of it."""
import math

import numpy as np
import pytest

from mixerlab import Blade, Disc, Material, Scene, Shell, Simulator

R = 0.00075


@pytest.mark.slow
def test_particle_on_disc_turns_with_it():
    """A sphere released at rest on the disc is carried round. Rolling without slipping, a lone
    sphere on a turntable circles the axis at (2/7) of the table's rate on its starting radius
    (dv/dt = 2/7 Omega z x v, from m dv/dt = F, I dw/dt = -a z x F and the no-slip condition).
    Checked within 2 %, with the contact point moving with the disc."""
    rpm = 30.0
    spin = rpm * 2 * math.pi / 60
    mass = 2500 * 4 / 3 * math.pi * R**3
    z0 = R - mass * 9.81 / 1000.0
    scene = Scene.from_arrays([[0.02, 0, z0]], radii=R, shell=Shell(0.07, 0.08), impeller=Disc(0.068), rpm=rpm)
    sim = Simulator(scene)
    sim.step(int(0.5 / sim.dt))
    f = sim.frame()
    x, v = f.x[0], f.v[0]
    r = math.hypot(x[0], x[1])
    omega_z = (x[0] * v[1] - x[1] * v[0]) / r**2
    assert omega_z == pytest.approx(2.0 / 7.0 * spin, rel=0.02)
    assert r == pytest.approx(0.02, rel=0.02)
    assert math.atan2(x[1], x[0]) == pytest.approx(2.0 / 7.0 * f.impeller_angle, rel=0.02)
    contact_v = v + np.cross(f.omega[0], [0, 0, -R])
    assert contact_v == pytest.approx(spin * np.array([-x[1], x[0], 0.0]), abs=0.01 * spin * r)


def test_particle_beyond_disc_stays_put():
    """The floor beyond the disc radius is stationary: a particle resting there does not move."""
    mass = 2500 * 4 / 3 * math.pi * R**3
    z0 = R - mass * 9.81 / 1000.0
    scene = Scene.from_arrays([[0.05, 0, z0]], radii=R, shell=Shell(0.07, 0.08), impeller=Disc(0.04), rpm=100)
    sim = Simulator(scene)
    sim.step(2000)
    assert np.abs(sim.frame().v[0]).max() < 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("direction", [1, -1])
def test_blade_pushes_particle_ahead(direction):
    """A particle just ahead of the turning blade is pushed along the blade's motion: its azimuthal
    velocity ends up near the blade speed there (at least half of it), never behind the blade."""
    rpm = 100.0
    spin = direction * rpm * 2 * math.pi / 60
    blade = Blade(arms=2, tip_radius=0.068, height=0.02, thickness=0.005)
    y = direction * (0.0025 + R + 0.0003)  # 0.3 mm in front of the leading face
    scene = Scene.from_arrays([[0.03, y, R]], radii=R, shell=Shell(0.07, 0.08), impeller=blade, rpm=rpm,
                              direction=direction)
    sim = Simulator(scene)
    sim.step(int(0.05 / sim.dt))
    f = sim.frame()
    x, v = f.x[0], f.v[0]
    r = math.hypot(x[0], x[1])
    v_theta = (x[0] * v[1] - x[1] * v[0]) / r
    assert direction * v_theta > 0.5 * abs(spin) * 0.03
    # still in front of the blade: its angle leads the blade's angle in the direction of motion
    lead = direction * (math.atan2(x[1], x[0]) - f.impeller_angle)
    assert lead > 0


def test_blade_corner_pushes_along_closest_point_normal():
    """A sphere touching the blade's top edge is pushed along the edge-to-centre direction."""
    blade = Blade(arms=2, tip_radius=0.03, height=0.01, thickness=0.004)
    d = R * 0.9 / math.sqrt(2)  # centre on the 45 degree line above the edge, overlap 0.1 R
    centre = [0.01, 0.002 + d, 0.01 + d]
    scene = Scene.from_arrays([centre], radii=R, floor=False, impeller=blade, gravity=(0, 0, 0),
                              particle_wall=Material(friction=0.0), domain_lo=(-0.04, -0.04, -0.01),
                              domain_hi=(0.04, 0.04, 0.04))
    force, torque = Simulator(scene).forces()
    direction = force[0] / np.linalg.norm(force[0])
    assert direction == pytest.approx([0.0, math.sqrt(0.5), math.sqrt(0.5)], abs=1e-5)
    assert np.linalg.norm(force[0]) == pytest.approx(1000.0 * 0.1 * R, rel=1e-4)
    assert np.abs(torque).max() < 1e-5 * np.linalg.norm(force[0]) * R  # a normal force has no lever arm
