"""The impeller's torque about +z and power: analytic cases, the power against the impeller work,
the sign under stirring, the run file, resume, the report and the browser lab's status."""
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mixerlab import Blade, Disc, Scene, Shell, Simulator
from mixerlab.app.server import status_markdown
from mixerlab.settings.config import Config
from mixerlab.lab.controller import Controller
from mixerlab.io import read_run
from mixerlab.protocol import OBSERVABLES, RECOLOUR, RUN, SETTLE, Protocol
from mixerlab.report.reproduction import analyze

R = 0.00075
G = 9.81
SMOKE = Path(__file__).resolve().parent.parent / "presets" / "smoke.toml"
ENV = dict(os.environ, ENABLE_TAICHI_HEADER_PRINT="false")


@pytest.mark.slow
@pytest.mark.parametrize("side", [1, -1])
def test_static_torque_of_a_sphere_held_against_the_blade(side):
    """A sphere pressed onto a face of the resting blade by gravity along -side y (no floor) at
    x0 = 20 mm: the blade pushes it with m g, so the motor holds (q x f)_z = side x0 m g, positive
    on the face that leads at +rpm; no power at rest. Started at the equilibrium overlap, float64."""
    blade = Blade(arms=2, tip_radius=0.03, height=0.01, thickness=0.004)
    mass = 2500 * 4 / 3 * math.pi * R**3
    x0 = 0.02
    y0 = side * (0.002 + R - mass * G / 1000.0)
    scene = Scene.from_arrays([[x0, y0, 0.005]], radii=R, floor=False, impeller=blade, gravity=(0, -side * G, 0),
                              rpm=0.0, domain_lo=(-0.04, -0.04, -0.01), domain_hi=(0.04, 0.04, 0.04))
    sim = Simulator(scene, precision="float64")
    sim.step(500)
    torque, power = sim.take_impeller_means()
    assert torque == pytest.approx(side * x0 * mass * G, rel=1e-9)
    assert power == 0.0
    assert sim.take_impeller_means() == (0.0, 0.0)  # no step since


def test_sphere_sliding_on_the_disc_costs_mu_m_g_r():
    """A sphere released at rest on the disc at r0 = 20 mm slides for ~15 ms (until it rolls) under
    Coulomb friction mu m g along the disc's motion: the torque is mu m g r0 (within 1e-4 over the
    first 5 ms; measured 7e-7) and the power is the spin times it."""
    rpm, r0 = 100.0, 0.02
    spin = rpm * 2 * math.pi / 60
    mass = 2500 * 4 / 3 * math.pi * R**3
    scene = Scene.from_arrays([[r0, 0, R - mass * G / 1000.0]], radii=R, shell=Shell(0.07, 0.08),
                              impeller=Disc(0.068), rpm=rpm)
    sim = Simulator(scene, precision="float64")
    mu = scene.particle_wall.friction
    sim.step(round(0.005 / sim.dt))
    torque, power = sim.take_impeller_means()
    assert torque == pytest.approx(mu * mass * G * r0, rel=1e-4)
    assert power == pytest.approx(spin * torque, rel=1e-12)


def _frames_of_a_protocol(config: Config) -> tuple[Simulator, dict]:
    """Run config's protocol in this process as `mixerlab run` does; each frame's time, stage,
    rpm, torque and power."""
    sim = Simulator(config)
    protocol = Protocol(config, sim)
    protocol.begin()
    rows = []

    def frame():
        obs = protocol.observables(sim.frame())
        rows.append((sim.t, obs["stage"], sim.control.rpm, obs["impeller_torque_Nm"], obs["impeller_power_W"]))

    frame()
    while not protocol.done:
        if protocol.schedule.is_frame(protocol.advance(500)):
            frame()
    return sim, dict(zip(("t", "stage", "rpm", "torque", "power"), map(np.array, zip(*rows))))


def test_power_integrates_to_the_impeller_work_and_is_spin_times_torque():
    """Smoke protocol, blade: the sum of power x frame interval over the frames is the impeller
    work the simulator keeps (diagnostics) to 1e-12; at every frame with the blade turning, the
    power (from f . v_wall) is the spin times the torque (from the lever arm) to 1e-6 (float32);
    the bed resists (torque > 0) while stirred; at rest (settling) the power is 0."""
    sim, f = _frames_of_a_protocol(Config.from_toml(SMOKE))
    work = float(np.sum(f["power"][1:] * np.diff(f["t"])))
    assert work == pytest.approx(sim.diagnostics()["impeller_work"], rel=1e-12)
    assert work > 0
    steady = (f["rpm"] > 0) & (f["rpm"] == np.roll(f["rpm"], 1))  # the same speed over the frame's interval
    spin = f["rpm"][steady] * 2 * math.pi / 60
    assert steady.sum() >= 10
    np.testing.assert_allclose(f["power"][steady], spin * f["torque"][steady], rtol=1e-6)
    assert (f["torque"][f["stage"] == RUN] > 0).all()
    assert (f["power"][f["stage"] <= SETTLE] == 0).all() and np.isfinite(f["torque"]).all()


@pytest.mark.slow
def test_means_survive_save_and_load_mid_interval():
    """A state saved between two frames carries the work and angular impulse not yet taken: the
    next frame's means after load_state are those of the uninterrupted run, bit for bit."""
    sim = Simulator(Config.from_toml(SMOKE))  # the blade turns from the fill on
    sim.step(2000)
    sim.take_impeller_means()
    sim.step(300)
    saved = sim.save_state()
    sim.step(300)
    want = sim.take_impeller_means()
    sim.load_state(*saved)
    sim.step(300)
    assert sim.take_impeller_means() == want and want[0] > 0


def _smoke_run(out: Path, *overrides: str) -> Path:
    sets = [a for o in overrides for a in ("--set", o)]
    done = subprocess.run([sys.executable, "-m", "mixerlab.cli", "run", str(SMOKE), "--out", str(out), "--quiet",
                           "--no-bed-cache", *sets], env=ENV, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return out


@pytest.mark.slow
@pytest.mark.parametrize("overrides, sign", [(("impeller.type=disc",), 1), (("impeller.direction=-1",), -1)])
def test_run_file_torque_has_the_sign_of_the_spin_and_the_report_shows_it(tmp_path, drawn, overrides, sign):
    """The disc at +rpm and the blade turning clockwise: the run file holds the torque and power of
    every frame, finite; over the run stage the torque has the sign of the spin and the power is
    positive; `analyze` reports their run-stage means and draws the torque figure."""
    run = read_run(_smoke_run(tmp_path / "run.h5", *overrides))
    assert set(OBSERVABLES) <= set(run.observables)
    torque, power = run.observables["impeller_torque_Nm"], run.observables["impeller_power_W"]
    assert np.isfinite(torque).all() and np.isfinite(power).all() and torque[0] == 0
    stirred = run.observables["stage"] == RUN
    assert (sign * torque[stirred] > 0).all() and (power[stirred] > 0).all()
    summary = analyze(tmp_path / "run.h5", tmp_path / "report")
    k = np.flatnonzero(stirred)
    span = run.times[k] - run.times[k - 1]
    assert summary["mean_torque_run_Nm"] == pytest.approx(np.sum(torque[k] * span) / np.sum(span), rel=1e-12)
    assert summary["mean_power_run_W"] > 0
    # the figure draws the run file's torque at every frame, as steps back to the frame before, the
    # recolour, and the run-stage mean from there to the end
    ax = drawn["smoke-torque.png"].axes[0]
    assert ax.lines[0].get_drawstyle() == "steps-pre"
    np.testing.assert_array_equal(ax.lines[0].get_xdata(), run.times)
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), torque)
    recolour = run.times[np.flatnonzero(run.observables["stage"] >= RECOLOUR)[0]]
    assert list(ax.lines[1].get_xdata()) == [recolour, recolour]
    (start, level), (end, level_end) = ax.collections[0].get_segments()[0]
    assert (start, end) == (recolour, run.times[-1]) and level == level_end == summary["mean_torque_run_Nm"]
    assert sign * level > 0
    assert "mean torque" in (tmp_path / "report" / "report.md").read_text()


def test_the_lab_status_shows_the_live_torque():
    """The browser lab's status carries the impeller torque and power of the last chunk, and the
    status line shows the torque next to % mixed."""
    ctrl = Controller(SMOKE, overrides=["protocol.settle_s=0.01"], bed_cache=None)
    try:
        snap = ctrl.wait_for(lambda s: s.status["phase"] == "running" and s.status["rpm"] == ctrl.rpm
                             and s.status["impeller_torque_Nm"] > 0, 120)
    finally:
        ctrl.close()
    assert snap.status["impeller_power_W"] > 0
    assert "torque **" in status_markdown(snap.status)
