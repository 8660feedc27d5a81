"""Same scene, seed and thread count: bit-identical trajectories."""
import numpy as np
import pytest

from mixerlab import Blade, Scene, Simulator
from mixerlab.settings.config import Config, ParticlesConfig, ShellConfig

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)


def _dense_bed():
    config = Config(shell=ShellConfig(radius_m=0.01, height_m=0.03),
                    particles=ParticlesConfig(count=600, bed_depth_m=0.008))
    scene = Scene.from_config(config)
    v = np.random.default_rng(4).normal(0, 0.3, (scene.n, 3))  # stirred up: many collisions
    return scene.replace(rpm=300.0, v=v)


def _run(scene, threads):
    sim = Simulator(scene, threads=threads)
    contacts = []
    for _ in range(10):
        sim.step(200)
        contacts.append(sim.diagnostics()["contacts"])
    f = sim.frame()
    assert sim.diagnostics()["rebuilds"] > 5 and max(contacts) > 40
    return f


def test_two_runs_identical_bytes():
    scene = _dense_bed()
    assert isinstance(scene.impeller, Blade) and scene.friction
    a, b = _run(scene, 2), _run(scene, 2)
    for name in ("x", "v", "omega"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes()


def test_thread_count_does_not_change_the_trajectory():
    """Gathered forces in a fixed order make the result independent of the thread count too."""
    scene = _dense_bed()
    a, b = _run(scene, 1), _run(scene, 2)
    assert a.x.tobytes() == b.x.tobytes()


def test_the_profile_steps_the_same_trajectory():
    """Simulator.step with timings launches the force pass in pieces, with the same arithmetic."""
    scene = _dense_bed()
    a = _run(scene, 2)
    sim = Simulator(scene, threads=2)
    timings = {}
    for _ in range(10):
        sim.step(200, timings=timings)
    b = sim.frame()
    sim.close()
    assert set(timings) == {"pairs", "walls", "integrate", "neighbours"}
    for name in ("x", "v", "omega"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes()


def test_a_guard_stops_a_batch_of_serial_steps_on_the_step_it_trips():
    """A serial scene runs many steps a launch (Simulator.SERIAL_BATCH); the launch ends on the step
    whose guard trips, so the stop names the same step, with the same diagnosis, as the thread pool's
    one launch a step. Two spheres 3 mm apart close at 40 m/s (k = 1000 N/m): the overlap guard."""
    from mixerlab import SimulationError

    r = 0.00075
    scene = Scene.from_arrays([[0, 0, 0.01], [2 * r + 3e-3, 0, 0.01]], velocities=[[20.0, 0, 0], [-20.0, 0, 0]],
                              radii=r, floor=False, gravity=(0, 0, 0), speed_limit=100.0)
    stops = []
    for threads in (1, 2):
        sim = Simulator(scene, threads=threads)
        assert sim.serial == (threads == 1)
        with pytest.raises(SimulationError, match="overlap guard") as stop:
            sim.step(500)
        stops.append((sim.steps, sim.frame().x.tobytes(), str(stop.value)))
    assert stops[0] == stops[1]
    assert 5 < stops[0][0] < 500 and f"(step {stops[0][0]})" in stops[0][2]
