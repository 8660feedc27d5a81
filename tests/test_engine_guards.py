"""Build-time refusals and run-time guards of the engine, and bit-identical continuation."""
import math

import numpy as np
import pytest

from mixerlab import ConfigError, Material, Scene, Shell, SimulationError, Simulator
from mixerlab.model.budget import capacity

R = 0.00075


def _pair(**options):
    return Scene.from_arrays([[0, 0, 0.01], [2 * R + 1e-5, 0, 0.01]], velocities=[[0.5, 0, 0], [-0.5, 0, 0]],
                             radii=R, floor=False, gravity=(0, 0, 0), **options)


def test_dt_above_an_eighth_of_tc_is_refused_naming_both():
    scene = _pair()
    t_c = scene.collision_time()
    Simulator(scene.replace(dt=t_c / 8))  # at the limit: accepted
    with pytest.raises(ConfigError) as err:
        Simulator(scene.replace(dt=t_c / 7))
    assert f"t_c = {t_c:.4g} s" in str(err.value) and f"'dt' = {t_c / 7:.4g} s" in str(err.value)


def test_collision_time_formula():
    """t_c = pi / sqrt(k/m - (c/2m)^2) with c = 2 zeta sqrt(m k)."""
    m = Material(k_n=1000.0, restitution=0.9)
    m_eff = 2.2e-6
    c = 2 * m.zeta * math.sqrt(m_eff * m.k_n)
    assert m.collision_time(m_eff) == pytest.approx(math.pi / math.sqrt(m.k_n / m_eff - (c / (2 * m_eff)) ** 2))
    assert m.zeta == pytest.approx(-math.log(0.9) / math.sqrt(math.pi**2 + math.log(0.9) ** 2))


@pytest.mark.slow
def test_escaped_particle_stops_with_diagnosis():
    scene = Scene.from_arrays([[0.0, 0.0, 0.01]], velocities=[[0, 0, 30.0]], radii=R, shell=Shell(0.01, 0.02))
    sim = Simulator(scene)
    with pytest.raises(SimulationError, match=r"escaped particle: particle 0 at x=.* left the domain"):
        sim.step(1000)


def test_non_finite_state_stops_with_diagnosis():
    scene = Scene.from_arrays([[0.0, 0.0, 0.01]], velocities=[[0, 0, 1e38]], radii=R, floor=False, speed_limit=math.inf,
                              gravity=(0, 0, 0), domain_lo=(-1, -1, -1), domain_hi=(1, 1, 1))
    sim = Simulator(scene)
    with pytest.raises(SimulationError, match="non-finite state: particle 0"):
        sim.step(3)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["x", "v", "omega"])
def test_nan_in_any_state_array_stops_with_diagnosis(name):
    """A NaN (as from a blown-up contact) in a position, velocity or spin trips the guard on the
    next step, whatever the fast path of the guard skips."""
    scene = Scene.from_arrays([[0.0, 0.0, 0.01], [0.005, 0.0, 0.01]], radii=R, floor=False, gravity=(0, 0, 0),
                              domain_lo=(-1, -1, -1), domain_hi=(1, 1, 1))
    sim = Simulator(scene)
    arrays, meta = sim.save_state()
    arrays[name] = arrays[name].copy()
    arrays[name][np.flatnonzero(arrays["ids"] == 1)[0], 0] = np.nan  # arrays are in the internal order
    sim.load_state(arrays, meta)
    with pytest.raises(SimulationError, match="non-finite state: particle 1"):
        sim.step(2)


def test_bad_arrays_are_refused():
    with pytest.raises(ConfigError, match="non-finite"):
        Scene.from_arrays([[0, 0, np.nan]])
    with pytest.raises(ConfigError, match="radius"):
        Scene.from_arrays([[0, 0, 0]], radii=-1.0)


def test_unavailable_arch_is_a_clear_error():
    """Asking for CUDA where Taichi finds no CUDA device is a one-line ConfigError, not a silent CPU fallback."""
    try:
        sim = Simulator(_pair(), arch="cuda")
    except ConfigError as exc:
        assert "'numerics.arch' = 'cuda': not available on this machine" in str(exc)
    else:
        assert sim.arch == "cuda"
        pytest.skip("this machine has a CUDA device")


@pytest.mark.slow
def test_frictionless_scene_keeps_no_history():
    sim = Simulator(_pair(particle_particle=Material(friction=0.0)))
    assert not sim.friction and sim.state.xi.shape == (2, 1, 1)
    assert Simulator(_pair()).state.xi.shape[1] == capacity(2)  # a row per particle (and room for more)


@pytest.mark.slow
def test_save_and_load_state_continue_bit_for_bit():
    rng = np.random.default_rng(0)
    x = np.array([[i * 1.6e-3, j * 1.6e-3, 1e-3 + k * 1.6e-3] for i in range(6) for j in range(6) for k in range(4)])
    x[:, :2] -= 4e-3
    scene = Scene.from_arrays(x, rng.normal(0, 0.2, x.shape), radii=R, shell=Shell(0.01, 0.03), rpm=0.0)
    a = Simulator(scene)
    a.step(300)
    arrays, meta = a.save_state()
    a.step(700)
    b = Simulator(scene)
    b.load_state(arrays, meta)
    b.step(700)
    assert a.frame().x.tobytes() == b.frame().x.tobytes()
    assert a.frame().omega.tobytes() == b.frame().omega.tobytes()
    assert b.t == pytest.approx(a.t) and b.steps == a.steps


def test_set_rpm_takes_effect_without_rebuild():
    sim = Simulator(_pair())
    sim.set_rpm(60.0)
    sim.step(10)
    assert sim.frame().impeller_angle == pytest.approx(2 * math.pi * 10 * sim.dt)
    with pytest.raises(ValueError, match="finite"):
        sim.set_rpm(float("inf"))


def test_overlap_guard_names_the_particle():
    """Two spheres driven into each other at 20 m/s with k = 1000 N/m overlap far past 10 % of d."""
    scene = _pair().replace(v=np.array([[20.0, 0, 0], [-20.0, 0, 0]]), speed_limit=100.0)
    with pytest.raises(SimulationError, match=r"overlap guard: particle [01] at .* overlaps particle [01] by .* \(limit 10 %\)"):
        Simulator(scene).step(200)


def test_speed_guard_uses_the_impeller_tip_speed():
    from mixerlab import Blade

    blade = Blade(tip_radius=0.009, height=0.005, thickness=0.002)
    scene = Scene.from_arrays([[0.005, 0.005, 0.01]], radii=R, shell=Shell(0.01, 0.03), impeller=blade, rpm=100.0)
    sim = Simulator(scene)
    fall = math.sqrt(2 * 9.81 * (2 * 0.03 + R))  # an open shell's grid reaches twice its height
    assert sim.speed_limit() == pytest.approx(10 * fall)
    sim.set_rpm(30000.0)
    assert sim.speed_limit() == pytest.approx(10 * 30000 * 2 * math.pi / 60 * 0.009)


def test_overlapping_start_is_refused():
    x = [[0, 0, 0.01], [1.2 * R, 0, 0.01]]  # overlap 40 % of d
    with pytest.raises(ConfigError, match=r"particle [01] overlaps particle [01] by 40\.0 % .* at the start"):
        Simulator(Scene.from_arrays(x, radii=R, floor=False, gravity=(0, 0, 0)))


def test_energy_budget_flags_a_gain_without_input():
    from mixerlab.engine.guards import EnergyBudget

    sim = Simulator(_pair(particle_particle=Material(restitution=0.9, friction=0.0)))
    budget = EnergyBudget(sim)
    sim.step(50)
    budget.check()  # the collision dissipated energy: fine
    gain, _ = budget.excess()
    assert gain < 0
    sim.state.v.from_numpy(sim.state.v.to_numpy() * 2)  # inject energy from nowhere
    with pytest.raises(SimulationError, match="energy guard: mechanical energy rose"):
        budget.check()


@pytest.mark.slow
def test_impeller_work_accounts_for_energy_gain():
    """A blade accelerating a bed: kinetic + potential energy gained never exceeds the impeller's work."""
    from mixerlab.settings.config import Config, ParticlesConfig, ShellConfig
    from mixerlab.engine.guards import EnergyBudget

    config = Config(shell=ShellConfig(radius_m=0.01, height_m=0.03), particles=ParticlesConfig(count=300, bed_depth_m=0.005))
    sim = Simulator(Scene.from_config(config).replace(rpm=0.0))
    sim.step(3000)  # settle a little
    budget = EnergyBudget(sim)
    sim.set_rpm(300.0)
    for _ in range(10):
        sim.step(300)
        budget.check()
    d = sim.diagnostics()
    assert d["impeller_work"] - budget.w0 > 0  # the blade did work on the bed
    gain, allowance = budget.excess()
    assert gain < allowance


@pytest.mark.slow
def test_start_overlapping_a_wall_is_refused():
    from mixerlab import Blade

    blade = Blade(arms=2, tip_radius=0.012, height=0.004, thickness=0.002)
    x = [[-0.0014, 0.0004, 0.004 + 0.7 * R]]  # 0.3 R into the blade top face: 15 % of d
    with pytest.raises(ConfigError, match=r"particle 0 overlaps the blade by 15\.0 % .* at the start"):
        Simulator(Scene.from_arrays(x, radii=R, shell=Shell(0.015, 0.03), impeller=blade))
    with pytest.raises(ConfigError, match=r"particle 0 overlaps the floor by 20\.0 %"):
        Simulator(Scene.from_arrays([[0, 0, 0.6 * R]], radii=R))


def test_reading_diagnostics_keeps_the_overlap_window_and_take_starts_a_new_one():
    """diagnostics() reports the largest overlap since the last take_max_overlap() without resetting
    it; take_max_overlap() returns it and starts a new window."""
    scene = Scene.from_arrays([[0, 0, 0.001], [0.00151, 0, 0.001]], velocities=[[0.05, 0, 0], [-0.05, 0, 0]],
                              radii=0.00075, gravity=(0, 0, 0), floor=False, domain_lo=(-0.01, -0.01, -0.01),
                              domain_hi=(0.01, 0.01, 0.01))
    sim = Simulator(scene, precision="float64")
    sim.step(80)  # one head-on impact, over by now: the overlap peaks near v sqrt(m_eff / k) = 0.3 % of d
    first = sim.diagnostics()["max_overlap"]
    assert 0.001 < first < 0.01 and sim.diagnostics()["max_overlap"] == first
    assert sim.take_max_overlap() == first and sim.diagnostics()["max_overlap"] == 0.0
