"""The controller layer: latest-wins requests, applied only between chunks, pause/step/reset,
rebuild, impeller switch, the stability guard and subscribers (smoke-sized scenes, seconds each)."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

import mixerlab.lab.scenes
from mixerlab.settings.config import ConfigError
from mixerlab.lab.controller import Controller
from mixerlab.lab.scenes import impeller_intrusions
from mixerlab.model.geometry import MeshImpeller
from mixerlab.model.scene import Blade, Disc
from mixerlab.engine.simulator import SimulationError

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)

SMOKE = Path(__file__).resolve().parent.parent / "presets" / "smoke.toml"
FAST = ["protocol.settle_s=0.01"]  # a short settle: these tests are about the controller


def running(snap) -> bool:
    return snap.status["phase"] == "running"


@pytest.fixture
def ctrl():
    c = Controller(SMOKE, overrides=FAST, bed_cache=None)
    c.wait_for(running, 120)
    yield c
    c.close()
    assert c.phase == "stopped" and c.loop_error is None


def test_latest_request_wins_under_concurrent_threads():
    c = Controller(SMOKE, overrides=FAST, bed_cache=None, start=False)
    try:
        c.set_rpm(10)
        c.set_rpm(20)
        c.set_colouring("annuli")
        c.set_colouring("layers")
        assert c.pending()["rpm"] == 20.0 and c.pending()["colouring"] == "layers"

        threads, per_thread = 8, 300
        last = {}

        def hammer(k: int) -> None:
            for i in range(per_thread):
                c.set_rpm(20 * k + 0.05 * i)  # increasing within a thread
                c.step_once(k + 1)           # adds up, never lost
                c.set_impeller("disc" if i % 2 else "blade")
            last[k] = 20 * k + 0.05 * (per_thread - 1)

        workers = [threading.Thread(target=hammer, args=(k,)) for k in range(threads)]
        for w in workers:
            w.start()
        for w in workers:
            w.join()
        pending = c.pending()
        # latest wins: the value left is some thread's last one (a later write replaced its earlier ones)
        assert pending["rpm"] in last.values()
        assert pending["step"] == per_thread * sum(k + 1 for k in range(threads))
        assert pending["impeller"] == "disc"  # every thread's last request
        final = pending["rpm"]

        c.start()  # the loop applies what is pending once the bed has settled
        snap = c.wait_for(lambda s: running(s) and s.status["target_rpm"] == final, 120)
        assert snap.status["impeller"] == "disc" and isinstance(c.sim.scene.impeller, Disc)
        assert c.pending() == {} or "step" not in c.pending()
    finally:
        c.close()


def test_requests_are_applied_only_between_chunks(ctrl):
    old = ctrl.rpm  # the requested speed the loop works toward (the applied one ramps to it)
    seen = {}
    real_chunk = ctrl._chunk

    def chunk(n):  # runs on the loop thread, in place of one chunk
        if "during" not in seen:
            asker = threading.Thread(target=ctrl.set_rpm, args=(old + 50.0,))
            asker.start()
            asker.join()  # the request is recorded while this chunk has not stepped yet
            seen["before"] = ctrl.rpm
            real_chunk(n)
            seen["during"] = ctrl.rpm
            seen["chunk"] = ctrl.chunks
        else:
            real_chunk(n)

    ctrl._chunk = chunk
    snap = ctrl.wait_for(lambda s: s.status["target_rpm"] == old + 50.0, 30)
    assert seen["before"] == old and seen["during"] == old  # untouched inside the chunk
    rpm_applied = [chunk for chunk, key in ctrl.applied if key == "rpm"]
    assert rpm_applied and rpm_applied[-1] >= seen["chunk"]   # taken after that chunk ended
    snap = ctrl.wait_for(lambda s: s.status["rpm"] == old + 50.0, 30)  # the speed ramps up to it
    assert snap.frame.rpm == old + 50.0


def test_pause_step_once_and_reset(ctrl):
    bed_arrays, bed_meta = ctrl._bed
    ctrl.pause()
    snap = ctrl.wait_for(lambda s: s.status["phase"] == "paused", 30)
    steps = snap.status["steps"]
    time.sleep(0.3)
    assert ctrl.latest().status["steps"] == steps  # paused: no stepping
    ctrl.step_once(7)
    snap = ctrl.wait_for(lambda s: s.status["steps"] >= steps + 7, 30)
    assert snap.status["steps"] == steps + 7 and snap.status["phase"] == "paused"
    ctrl.step_once(3)
    ctrl.step_once(4)  # step requests add up
    snap = ctrl.wait_for(lambda s: s.status["steps"] >= steps + 14, 30)
    assert snap.status["steps"] == steps + 14

    ctrl.reset()
    snap = ctrl.wait_for(lambda s: s.status["steps"] == bed_meta["steps"], 30)
    x_bed = np.empty_like(bed_arrays["x"])
    x_bed[bed_arrays["ids"]] = bed_arrays["x"]  # internal order -> scene order
    np.testing.assert_allclose(snap.frame.x, x_bed)
    assert snap.status["revolutions"] == 0.0 and snap.status["phase"] == "paused"
    assert len(snap.curve.revolutions) == 1  # the mixing curve restarted at the reset's recolour

    ctrl.resume()
    snap = ctrl.wait_for(lambda s: running(s) and s.status["steps"] > bed_meta["steps"] + 100, 30)
    assert snap.frame.impeller_angle != bed_meta["angle"]  # the impeller turns again


def test_rebuild_with_another_particle_count(ctrl):
    n0 = ctrl.latest().status["n"]
    ctrl.set_rpm(90.0)
    seen = []
    sub = ctrl.subscribe(lambda s: seen.append((s.status["phase"], s.status["n"], s.status["steps"])))
    ctrl.rebuild(count=150)
    snap = ctrl.wait_for(lambda s: running(s) and s.status["n"] == 150 and s.status["target_rpm"] == 90.0, 120)
    sub.close()
    assert n0 != 150
    assert ("building", n0) in [(phase, n) for phase, n, _ in seen]  # the old scene is shown while building
    settled = round(ctrl.config.protocol.settle_s / snap.status["dt"])
    ran = [steps for phase, n, steps in seen if n == 150 and phase in ("running", "paused")]
    assert min([snap.status["steps"], *ran]) >= settled  # the new bed settled for settle_s before the impeller ran
    assert snap.frame.x.shape == (150, 3) and snap.labels["quadrants"].shape == (150,)
    ctrl.rebuild(count=0)  # back to the preset's count; the user's rpm survives a rebuild
    snap = ctrl.wait_for(lambda s: running(s) and s.status["n"] == n0, 120)
    assert snap.status["target_rpm"] == 90.0
    snap = ctrl.wait_for(lambda s: s.status["rpm"] == 90.0, 60)  # ramped up from the settled bed's rest
    assert np.isfinite(snap.frame.x).all()


def test_refused_rebuild_keeps_the_old_scene_running(ctrl, monkeypatch):
    sim, n0 = ctrl.sim, ctrl.latest().status["n"]
    ctrl.rebuild(count=100_000)  # more than the smoke shell holds: the fill refuses it
    snap = ctrl.wait_for(lambda s: "rebuild refused" in s.status["warning"], 60)
    snap = ctrl.wait_for(lambda s: running(s) and s.status["steps"] > snap.status["steps"] + 50, 60)
    assert "particles.count" in snap.status["warning"] and snap.status["n"] == n0 and ctrl.sim is sim

    def refuse(*args, **kwargs):
        raise ConfigError("scene: refused by the Simulator (test)")

    monkeypatch.setattr(mixerlab.lab.scenes, "Simulator", refuse)  # the new Simulator refuses the scene
    ctrl.pause()
    ctrl.rebuild(count=150)
    snap = ctrl.wait_for(lambda s: "(test)" in s.status["warning"], 60)
    assert snap.status["phase"] == "paused" and snap.status["n"] == n0 and ctrl.sim is sim  # kept, still paused
    ctrl.resume()
    ctrl.wait_for(lambda s: running(s) and s.status["steps"] > snap.status["steps"] + 50, 60)


def test_rebuild_refused_while_settling_finishes_the_bed():
    c = Controller(SMOKE, overrides=FAST, bed_cache=None, start=False)
    try:
        c.rebuild(count=100_000)  # taken while the first bed settles: the bed is abandoned, then the rebuild refused
        c.start()
        snap = c.wait_for(lambda s: running(s) and "rebuild refused" in s.status["warning"], 120)
        assert (snap.labels["quadrants"] >= 0).all()  # the bed finished settling and was recoloured
        c.reset()
        snap = c.wait_for(lambda s: s.status["revolutions"] == 0.0, 30)
        assert snap.status["steps"] == round(c.config.protocol.settle_s / snap.status["dt"])
    finally:
        c.close()
    assert c.loop_error is None


def test_steps_asked_for_while_settling_add_up():
    c = Controller(SMOKE, overrides=FAST, bed_cache=None, start=False)
    real_take = c._take

    def take():  # a click that lands between the settling loop taking the requests and putting them back
        req = real_take()
        if c.phase == "settling" and req.get("step") == 5:
            c.step_once(3)
        return req

    c._take = take
    try:
        c.pause()
        c.step_once(5)
        c.start()
        snap = c.wait_for(lambda s: s.status["phase"] == "paused", 120)
        assert snap.status["steps"] == c._bed[1]["steps"] + 8
    finally:
        c.close()


def test_impeller_switch_takes_effect_and_blade_returns_clear(ctrl):
    steps = ctrl.latest().status["steps"]
    ctrl.set_impeller("disc")
    snap = ctrl.wait_for(lambda s: s.status["impeller"] == "disc", 60)
    assert isinstance(ctrl.sim.scene.impeller, Disc) and isinstance(snap.impeller, Disc)
    assert snap.status["steps"] >= steps  # the same trajectory goes on
    ctrl.wait_for(lambda s: s.status["steps"] > snap.status["steps"] + 500, 60)  # the bed flows into the blade's place

    ctrl.set_impeller("blade")
    snap = ctrl.wait_for(lambda s: s.status["impeller"] == "blade", 60)
    assert snap.status["timings"]["switch_built"] is False  # the blade Simulator was kept: no rebuild
    blade = ctrl.sim.scene.impeller
    assert isinstance(blade, Blade)
    r = snap.frame.radius
    inside = impeller_intrusions(snap.frame.x, r, blade, snap.frame.impeller_angle, 0.02 * 2 * r.mean())
    assert not inside.any()  # spheres in the blade's way were moved before it came back
    snap = ctrl.wait_for(lambda s: s.status["steps"] > snap.status["steps"] + 300, 60)
    assert snap.status["phase"] == "running" and snap.status["max_overlap"] < 0.1


def test_the_lab_offers_the_shipped_meshes_and_switches_to_one(ctrl):
    """The impeller menu lists the shipped meshes; choosing the pitched one builds it scaled with the
    shell, moves the spheres in its way, and the bed goes on stirring against it."""
    assert {"blade", "disc", "mesh:pitched-3", "mesh:paper-blade"} <= set(ctrl.impellers)
    with pytest.raises(ValueError, match="impeller = 'mesh:none'"):
        ctrl.set_impeller("mesh:none")
    ctrl.set_impeller("mesh:pitched-3")
    snap = ctrl.wait_for(lambda s: s.status["impeller"] == "mesh:pitched-3", 120)
    pitched = snap.impeller
    assert isinstance(pitched, MeshImpeller) and not snap.status["warning"]
    assert pitched.tip_radius == pytest.approx(0.050 * ctrl.config.shell.radius_m / 0.070, rel=1e-6)
    r = snap.frame.radius
    assert not impeller_intrusions(snap.frame.x, r, pitched, snap.frame.impeller_angle, 0.02 * 2 * r.mean()).any()
    snap = ctrl.wait_for(lambda s: s.status["steps"] > snap.status["steps"] + 300, 120)
    assert snap.status["phase"] == "running" and snap.status["max_overlap"] < 0.1
    assert snap.status["impeller_torque_Nm"] > 0  # the bed resists the impeller turning at +rpm


def test_stability_guard_pauses_and_reports(ctrl):
    sim = ctrl.sim

    def broken(n=1, timings=None):
        raise SimulationError("non-finite state: particle 3 (test)")

    sim.step = broken
    snap = ctrl.wait_for(lambda s: s.status["phase"] == "error", 30)
    assert "non-finite state: particle 3 (test)" in snap.status["warning"] and snap.status["paused"]
    ctrl.resume()  # refused: a tripped run needs a reset
    time.sleep(0.3)
    assert ctrl.latest().status["phase"] == "error"
    del sim.step
    ctrl.reset()
    snap = ctrl.wait_for(lambda s: running(s) and s.status["warning"] == "", 30)
    steps = snap.status["steps"]
    ctrl.wait_for(lambda s: s.status["steps"] > steps, 30)


def test_slow_subscriber_never_slows_the_loop_and_mixing_is_tracked(ctrl):
    fast, slow = [], []
    s1 = ctrl.subscribe(lambda snap: fast.append(snap.seq))
    s2 = ctrl.subscribe(lambda snap: (time.sleep(0.6), slow.append(snap.seq)))
    chunks = ctrl.chunks
    ctrl.recolour()
    time.sleep(2.5)
    s1.close()
    s2.close()
    assert len(fast) >= 10 and len(slow) <= 5
    assert fast == sorted(fast) and s2.dropped > 0  # the slow one saw only the latest snapshots
    assert ctrl.chunks > chunks + 20
    latest = ctrl.latest()
    curve, status = latest.curve, latest.status
    assert len(curve.revolutions) >= 3 and np.all(np.diff(curve.revolutions) >= 0)
    assert curve.revolutions[0] == 0.0  # the curve restarted at the recolour
    assert curve.revolutions[-1] <= status["revolutions_since_recolour"] <= status["revolutions"]
    assert np.isfinite(curve.quadrants).all() and np.isfinite(curve.annuli).all()
    assert (status["percent_mixed_quadrants"], status["percent_mixed_annuli"]) == (curve.quadrants[-1], curve.annuli[-1])
    assert status["publish_fps"] <= ctrl.publish_hz * 1.3  # capped
    assert status["revolutions_since_recolour"] > 0
