"""A closed Simulator's fields are kept for the next one of the same shapes (engine/pool.py): that
one's kernels are compiled already, and it steps exactly as a Simulator with new fields does (every kept field
is zeroed first, so nothing of the earlier run leaks in: springs, touch bits, work, status)."""
from pathlib import Path

import numpy as np
import pytest
import taichi as ti

from mixerlab import Scene, Simulator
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
