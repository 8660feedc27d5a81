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
