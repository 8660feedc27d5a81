"""A closed Simulator's fields are kept for the next one of the same shapes (engine/pool.py): that
one's kernels are compiled already, and it steps exactly as a Simulator with new fields does (every kept field
is zeroed first, so nothing of the earlier run leaks in: springs, touch bits, work, status)."""
from pathlib import Path

import numpy as np
import pytest
import taichi as ti

from mixerlab import Scene, Simulator
from mixerlab.model.budget import capacity
from mixerlab.settings.config import Config

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)

SMOKE = Path(__file__).resolve().parent.parent / "presets" / "smoke.toml"


def test_a_kept_field_set_steps_as_new_fields_do():
    """The kept set is the closed Simulator's own Model and State objects: the template arguments
    Taichi keys its compiled kernels by, so none is compiled again (the time it saves is measured in
    docs/PERFORMANCE.md, not asserted)."""
    scene = Scene.from_config(Config.from_toml(SMOKE)).replace(rpm=200.0)
    first = Simulator(scene)
    first.step(400)  # springs, touch bits, work and the overlap maximum are all non-zero now
    assert first.state.work.to_numpy().sum() > 0 and np.abs(first.state.xi.to_numpy()).max() > 0
    model = first.model
    first.close()
    unguarded = Simulator(scene.replace(guards=False))  # the same shapes, other code compiled in: other fields
    assert unguarded.model is not model and not unguarded.model.guards
    kept = Simulator(scene)
    assert kept.model is model  # the kept set, not a new one
    kept.step(300)
    new = Simulator(scene)  # built while `kept` holds the set: fields of its own
    assert new.model is not model
    new.step(300)
    ti.sync()
    for name in ("x", "v", "omega", "xi", "work"):
        np.testing.assert_array_equal(getattr(kept.state, name).to_numpy(), getattr(new.state, name).to_numpy(), name)
    measured = lambda sim: {k: v for k, v in sim.diagnostics().items() if k != "steps_per_second"}  # noqa: E731
    assert measured(kept) == measured(new)


def test_a_scene_of_fewer_particles_steps_in_the_kept_fields_of_a_larger_one():
    """Fields have room for capacity(n) particles (model.budget), so a scene of 400 particles takes
    the kept fields of one of 425: the kernels loop over the count in use. The larger run's rows past
    the count (springs, lists, work) must not leak into the smaller one: it steps bit for bit as in
    fields of its own."""
    scene = Scene.from_config(Config.from_toml(SMOKE)).replace(rpm=200.0)
    fewer = scene.first(400)
    assert capacity(fewer.n) == capacity(scene.n) and fewer.n < scene.n
    larger = Simulator(scene)
    larger.step(400)
    model = larger.model
    larger.close()
    kept = Simulator(fewer)
    assert kept.model is model  # the larger scene's set: no kernel compiled again
    kept.step(300)
    new = Simulator(fewer)
    assert new.model is not model
    new.step(300)
    a, b = kept.save_state()[0], new.save_state()[0]
    assert a["x"].shape == (400, 3)  # the rows in use only
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], name)
    for name in ("xi", "nbr", "work", "touching"):  # and the rows past the count are still zero
        rows = getattr(kept.state, name).to_numpy()
        assert not np.any(rows[:, 400:] if name in ("xi", "nbr") else rows[400:]), name


def test_capacity_rounds_up_by_at_most_half_and_is_a_few_sizes():
    sizes = [capacity(n) for n in range(1, 200_001)]
    assert all(c >= n for n, c in enumerate(sizes, 1)) and sizes == sorted(sizes)
    assert sizes[0] == 1024 and max(c / n for n, c in enumerate(sizes, 1) if n > 1024) <= 1.5
    assert sorted(set(sizes)) == [1024, 1536, 2048, 3072, 4096, 6144, 8192, 12288, 16384, 24576, 32768, 49152, 65536,
                                  98304, 131072, 196608, 262144]  # a few compiled shapes
