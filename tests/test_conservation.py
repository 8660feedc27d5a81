"""Energy for e = 1 and momentum in free space."""
import numpy as np
import pytest

from mixerlab import Material, Scene, Shell, Simulator

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)

R = 0.00075


def _gas(n, box, speed, rng):
    """n non-overlapping spheres on a jittered lattice in a cube of side `box` centred at z = box/2."""
    side = int(np.ceil(n ** (1 / 3)))
    assert box / side > 2 * R
    g = (np.arange(side) + 0.5) / side * box - box / 2
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)[:n]
    pts += rng.uniform(-0.1, 0.1, pts.shape) * (box / side - 2 * R)
    pts[:, 2] += box / 2
    return pts, rng.normal(0, speed, (n, 3))


def _elastic_energy(f, k_pp, k_pw, shell):
    """Kinetic + spring energy [J]: 1/2 k delta^2 per overlapping pair and wall contact."""
    m = 2500 * 4 / 3 * np.pi * f.radius**3
    ke = 0.5 * np.sum(m * np.sum(f.v**2, 1)) + 0.5 * np.sum(0.4 * m * f.radius**2 * np.sum(f.omega**2, 1))
    d = np.linalg.norm(f.x[:, None] - f.x[None], axis=-1)
    overlap = np.triu(np.clip(f.radius[:, None] + f.radius[None] - d, 0, None), 1)
    walls = np.clip(f.radius - f.x[:, 2], 0, None) ** 2 + np.clip(f.x[:, 2] + f.radius - shell.height, 0, None) ** 2
    walls += np.clip(np.hypot(f.x[:, 0], f.x[:, 1]) + f.radius - shell.radius, 0, None) ** 2
    return ke + 0.5 * k_pp * np.sum(overlap**2) + 0.5 * k_pw * np.sum(walls), ke


def test_elastic_gas_in_closed_shell_conserves_energy():
    """e = 1, mu = 0, no gravity, 216 spheres bouncing in a closed shell for 100 collision times
    (many collisions each): energy drifts less than 0.5 % (float64 isolates the scheme's error:
    symplectic Euler's error stays bounded; what remains is the onset of each contact between steps)."""
    rng = np.random.default_rng(3)
    shell = Shell(0.0095, 0.012, lid=True)
    x, v = _gas(216, 0.011, 0.3, rng)
    elastic = Material(restitution=1.0, friction=0.0)
    scene = Scene.from_arrays(x, v, radii=R, shell=shell, gravity=(0, 0, 0), particle_particle=elastic,
                              particle_wall=elastic)
    sim = Simulator(scene, precision="float64")
    e0, ke0 = _elastic_energy(sim.frame(), 1000.0, 1000.0, shell)
    steps = int(100 * sim.t_c / sim.dt)
    sim.step(steps // 2)
    sim.step(steps - steps // 2)
    e1, ke1 = _elastic_energy(sim.frame(), 1000.0, 1000.0, shell)
    assert sim.diagnostics()["rebuilds"] > 10  # the particles really moved and met
    assert abs(e1 - e0) / e0 < 0.005
    assert abs(ke1 - ke0) / ke0 < 0.02  # kinetic alone differs by what springs hold at that instant


@pytest.mark.parametrize("precision,tol", [("float64", 1e-11), ("float32", 2e-5)])
def test_free_space_momentum(precision, tol):
    """Dissipative, frictional collisions in free space: total linear momentum is conserved to
    round-off, since the gathered pair forces are exact negatives of each other."""
    rng = np.random.default_rng(5)
    x, v = _gas(343, 0.012, 0.5, rng)
    scene = Scene.from_arrays(x, v, rng.normal(0, 50, (343, 3)), radii=R, floor=False, gravity=(0, 0, 0),
                              particle_particle=Material(restitution=0.5, friction=0.4),
                              domain_lo=(-0.06, -0.06, -0.06), domain_hi=(0.06, 0.06, 0.07))
    sim = Simulator(scene, precision=precision)
    m = scene.mass
    p0 = (m[:, None] * sim.frame().v.astype(np.float64)).sum(0)
    scale = (m * np.linalg.norm(v, axis=1)).sum()
    sim.step(3000)
    f = sim.frame()
    p1 = (m[:, None] * f.v.astype(np.float64)).sum(0)
    assert sim.diagnostics()["rebuilds"] > 5
    assert np.abs(p1 - p0).max() < tol * scale
    ke = 0.5 * (m * (f.v.astype(np.float64) ** 2).sum(1)).sum()
    assert ke < 0.5 * (m * (v**2).sum(1)).sum()  # and collisions did dissipate energy
