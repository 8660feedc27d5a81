"""Hard case 11: particles exactly on cell boundaries, on the axis and on the blade's mid-plane."""
import numpy as np
import pytest

from mixerlab import Blade, Scene, Shell, Simulator

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)

R = 0.00075


def test_degenerate_positions_run_cleanly():
    """Exact cell faces, the axis (where the shell normal is undefined) and the blade's mid-plane
    (above it, and in line with it beyond the tip): no NaN, nothing escapes, overlaps stay small."""
    blade = Blade(arms=2, tip_radius=0.012, height=0.004, thickness=0.002)
    shell = Shell(0.015, 0.03)
    # a probe of as many particles (in a row, apart) for the cell size; closed, it leaves the run its
    # fields of the same shapes, so the run's Simulator compiles nothing again (engine/pool.py)
    probe = Scene.from_arrays([[-0.012 + 0.002 * k, 0.002, 0.01] for k in range(12)], radii=R, shell=shell,
                              impeller=blade)
    sim = Simulator(probe)
    cell = sim.cell
    sim.close()
    lo = probe.domain()[0]
    on_faces = lo + cell * np.array([[8, 8, 4], [9, 8, 4], [8, 9, 4], [8, 8, 5], [10, 10, 5], [11, 10, 5]], float)
    on_axis = [[0.0, 0.0, 0.0048 + R], [0.0, 0.0, 0.008], [0.0, 0.0, 0.0096]]
    mid_plane = [[0.006, 0.0, 0.0048 + R], [0.0135, 0.0, R], [-0.0135, 0.0, R + 0.002]]
    x = np.concatenate([on_faces, on_axis, mid_plane])
    scene = Scene.from_arrays(x, radii=R, shell=shell, impeller=blade, rpm=200.0)
    sim = Simulator(scene)
    for _ in range(20):
        sim.step(500)
        d = sim.diagnostics()
        assert d["max_overlap"] < 0.10
    f = sim.frame()
    assert np.isfinite(f.x).all() and np.isfinite(f.v).all()
    assert (np.hypot(f.x[:, 0], f.x[:, 1]) < shell.radius).all() and (f.x[:, 2] > 0).all()
    assert (f.x[:, 2] < 0.012).all()  # nothing thrown out of the mixer
