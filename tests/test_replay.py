"""`mixerlab serve --replay`: recorded runs played on the page. Seeking shows the file's frame of that
time, the colouring switch recolours without resending positions, the % mixed curve is the analysis of
the recorded frames, the speed sets the clock's rate, two runs share one clock, and bad values sent
through viser's wire protocol are refused (tests/test_lab_security.HostileClient)."""
from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np
import pytest

from mixerlab.analysis.bed import measure_bed
from mixerlab.analysis.labels import colour_labels
from mixerlab.analysis.mixing import mixing_state
from mixerlab.app.drawing import PALETTES, SIDE_BY_SIDE_RADII
from mixerlab.app.replay import ReplayServer
from mixerlab.io import RunWriter, read_run
from mixerlab.lab import Classroom, Replay
from mixerlab.model.frame import Frame
from mixerlab.settings.config import Config
from mixerlab.settings.presets import PRESET_DIR
from tests.test_lab_security import HostileClient, free_port, wait_until

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)

TOKEN = "teacher-token-for-tests-0123456789"


def mixerlab(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mixerlab.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The smoke preset run with its blade and with a disc (about 430 spheres, 0.23 s, 27 frames each)."""
    folder = tmp_path_factory.mktemp("runs")
    jobs = {kind: subprocess.Popen([sys.executable, "-m", "mixerlab.cli", "run", "smoke", "--quiet", "--out",
                                    str(folder / f"{kind}.h5"), "--bed-cache", str(folder / "beds"),
                                    "--set", f"impeller.type={kind}"], stderr=subprocess.PIPE, text=True)
            for kind in ("blade", "disc")}
    for kind, job in jobs.items():
        assert job.wait(900) == 0, job.stderr.read()
    return {kind: folder / f"{kind}.h5" for kind in jobs}


@pytest.fixture(scope="module")
def long_run(tmp_path_factory):
    """A 2 s run file of 300 spheres turning about the axis, written with the project's RunWriter."""
    path = tmp_path_factory.mktemp("long") / "long.h5"
    config = Config.from_toml(PRESET_DIR / "smoke.toml")
    rng = np.random.default_rng(1)
    r, phi, z = 0.018 * np.sqrt(rng.random(300)), 2 * math.pi * rng.random(300), 0.008 * rng.random(300)
    with RunWriter(path, radius=np.full(300, 0.0015), parameters=config.to_dict(), provenance={},
                   observables=["stage"]) as writer:
        for k, t in enumerate(np.linspace(0.0, 2.0, 201)):
            x = np.stack([r * np.cos(phi + t * 10 / (1 + 100 * r)), r * np.sin(phi + t * 10 / (1 + 100 * r)), z], 1)
            zeros = np.zeros((300, 3))
            writer.write_frame(Frame(t=float(t), step=k, x=x, v=zeros, omega=zeros, radius=np.full(300, 0.0015),
                                     labels=np.zeros(300, np.int32), impeller_angle=float(t), rpm=60 / math.pi),
                               {"stage": 3.0 if k == 20 else (2.0 if k < 20 else 4.0)})
    return path


def start(paths, classroom=None, **kwargs):
    """A paused replay of paths and its page, once the page has drawn it."""
    replay = Replay([str(p) for p in paths], play=False, **kwargs)
    page = ReplayServer(replay, port=free_port(), classroom=classroom)  # not 8080: test_serve holds that one
    wait_until(lambda: page.drawn > 0)
    return replay, page


@pytest.fixture()
def smoke(runs):
    """The blade run paused on its page, and a client connected to it."""
    replay, page = start([runs["blade"]])
    client = HostileClient(page.url)
    wait_until(lambda: len(page.server.get_clients()) == 1)
    yield replay, page, client, read_run(runs["blade"])
    client.close()
    page.close()
    replay.close()


def uuid(handle) -> str:
    return handle._impl.uuid


def drawn_at(page, t: float):
    """Wait until the page has drawn the clock at t [s]; the view drawn."""
    wait_until(lambda: page.last_drawn is not None and page.last_drawn.status["t"] == t)
    return page.last_drawn


def test_seeking_shows_the_frame_of_that_time(smoke):
    replay, page, client, run = smoke
    times = run.times
    middle = 0.5 * (times[10] + times[11])
    for t, expected in ((times[0], 0), (times[10], 10), (middle, 10), (times[-1], run.n_frames - 1),
                        (0.5 * (times[15] + times[16]), 15)):
        client.update(uuid(page.time_slider), value=float(t))  # through the wire, as the page's slider sends it
        view = drawn_at(page, float(t))
        assert view.scenes[0].status["frame"] == expected
        np.testing.assert_array_equal(page.views[0].cloud.points, run.positions[expected])
        assert page.views[0].impeller.wxyz[3] == pytest.approx(math.sin(0.5 * run.impeller_angle[expected]))
    assert page.time_slider.value == pytest.approx(0.5 * (times[15] + times[16]))


def test_a_seek_goes_to_the_time_sent_even_if_the_clock_moved_the_slider_since(smoke):
    """The clock sets the time slider as the page draws. A draw that lands after viser took a client's
    value but before the seek ran must not turn the seek into one to the drawn time (CI once lost a
    seek so: the curve's progress redraws a paused page)."""
    replay, page, client, run = smoke
    shown = float(run.times[3])
    replay.seek(shown)
    drawn_at(page, shown)
    state, sync = page.time_slider._impl, page.time_slider._impl.sync_cb

    def a_draw_lands_now(client_id, updates):  # viser calls this once it has applied the client's value
        page.time_slider.value = shown  # as the drawing thread does
        if sync is not None:
            sync(client_id, updates)

    state.sync_cb = a_draw_lands_now
    client.update(uuid(page.time_slider), value=float(run.times[12]))
    assert drawn_at(page, float(run.times[12])).scenes[0].status["frame"] == 12


def test_the_colouring_switch_changes_the_colours_and_not_the_positions(smoke):
    replay, page, client, run = smoke
    rc = int(np.flatnonzero(run.observables["stage"] >= 3)[0])
    t = float(run.times[rc + 3])
    replay.seek(t)
    drawn_at(page, t)
    points, sent = page.views[0].cloud.points.copy(), page.views[0].points_sent
    x0, R = run.positions[rc], run.parameters["shell"]["radius_m"]
    depth = measure_bed(x0, run.radius, R).depth_m
    drawn = {}
    for colouring in ("quadrants", "annuli", "layers", "quadrants"):
        client.update(uuid(page.colouring_dd), value=colouring)
        wait_until(lambda: page.last_drawn.status["colouring"] == colouring)
        labels = colour_labels(colouring, x0, R, depth, float(run.impeller_angle[rc]))
        drawn[colouring] = page.views[0].cloud.colors.copy()
        np.testing.assert_array_equal(drawn[colouring], PALETTES[colouring][labels])
        np.testing.assert_array_equal(page.views[0].cloud.points, points)
        assert page.views[0].points_sent == sent  # the positions were not sent again
    assert not np.array_equal(drawn["quadrants"], drawn["annuli"])
    replay.seek(float(run.times[rc - 1]))  # before the recolour: grey
    drawn_at(page, float(run.times[rc - 1]))
    assert (page.views[0].cloud.colors == 160).all()


def test_the_curve_is_the_analysis_of_the_recorded_frames(smoke):
    replay, page, client, run = smoke
    rec = replay.recordings[0]
    wait_until(lambda: rec.curve_done, 60)
    rc = int(np.flatnonzero(run.observables["stage"] >= 3)[0])
    x0, R = run.positions[rc], run.parameters["shell"]["radius_m"]
    depth = measure_bed(x0, run.radius, R).depth_m
    cell = 3.5 * 2 * float(np.mean(run.radius))  # lab.loop.MIX_CELL_DIAMETERS mean diameters, as the live lab
    expected = {}
    for colouring in ("quadrants", "annuli"):
        labels = colour_labels(colouring, x0, R, depth, float(run.impeller_angle[rc]))
        expected[colouring] = [mixing_state(run.positions[k], labels, cell, n_classes=4, n_shuffles=0).percent_mixed_mean
                               for k in range(rc, run.n_frames)]
    revolutions = (run.impeller_angle[rc:] - run.impeller_angle[rc]) / (2 * math.pi)
    replay.seek(float(run.times[-1]))
    view = drawn_at(page, float(run.times[-1]))
    curve = view.scenes[0].curve
    np.testing.assert_allclose(curve.revolutions, revolutions, rtol=1e-12)
    np.testing.assert_array_equal(curve.quadrants, expected["quadrants"])
    np.testing.assert_array_equal(curve.annuli, expected["annuli"])
    assert expected["quadrants"][-1] > expected["quadrants"][0] + 5  # the blade mixes the quadrants
    x, q, a = page.plot.data
    np.testing.assert_array_equal(q, expected["quadrants"])
    # up to the current time only
    replay.seek(float(run.times[rc + 4]))
    view = drawn_at(page, float(run.times[rc + 4]))
    assert len(view.scenes[0].curve.revolutions) == 5
    wait_until(lambda: len(page.plot.data[0]) == 5)
    np.testing.assert_array_equal(page.plot.data[2], expected["annuli"][:5])


@pytest.mark.parametrize("speed", [1.0, 2.0])
def test_the_speed_sets_how_fast_the_clock_runs(long_run, speed):
    """Over 0.6 s of wall time the clock advances speed x 0.6 s. The clock is read when asked (Replay.time),
    so the error is the gap between the two clock readings and the test's own, a few ms at most on a
    loaded machine (a GIL switch is 5 ms): 3 % of 0.6 s. The views drawn follow it: each shows the
    frame at the clock's time, the clock's time drawn at most 1/15 s plus a busy moment behind."""
    replay, page = start([long_run])
    try:
        replay.set_speed(speed)
        replay.play()
        drawn = []
        sub = replay.subscribe(lambda view: drawn.append((time.monotonic(), view.status["t"])))
        w0, t0 = time.monotonic(), replay.time()
        time.sleep(0.6)
        w1, t1 = time.monotonic(), replay.time()
        sub.close()
        assert (t1 - t0) / (w1 - w0) == pytest.approx(speed, rel=0.03)
        for wall, t in drawn[1:]:
            assert t0 + speed * (wall - w0) - speed * 0.2 <= t <= t0 + speed * (wall - w0) + 0.02
        assert len(drawn) >= 5
    finally:
        page.close()
        replay.close()


END = 0.23021599


@pytest.mark.parametrize("control, value, says", [
    ("time_slider", -1.0, "time = -1.0: must be a finite number in 0..0.2302 s"),
    ("time_slider", 1.0, "time = 1.0: must be a finite number in 0..0.2302 s"),
    ("time_slider", float("nan"), "time = nan: must be a finite number"),
    ("time_slider", "0.1", "time = '0.1': must be a finite number"),
    ("time_slider", True, "time = True"),
    ("time_slider", None, "time = None"),
    ("speed_slider", 0.0, "speed = 0.0: must be a finite number in 0.1..10"),
    ("speed_slider", 11, "speed = 11: must be a finite number in 0.1..10"),
    ("speed_slider", 1e308, "speed = 1e+308"),
    ("speed_slider", float("inf"), "speed = inf"),
    ("speed_slider", "2", "speed = '2'"),
    ("colouring_dd", "rainbow", "colouring = 'rainbow': allowed quadrants, annuli, layers"),
    ("colouring_dd", "../../etc/passwd", "colouring = '../../etc/passwd'"),
    ("colouring_dd", 3, "colouring = 3"),
])
def test_a_bad_value_is_refused_with_one_line_and_changes_nothing(smoke, control, value, says):
    replay, page, client, run = smoke
    handle = getattr(page, control)
    before, clock = handle.value, (replay.time(), replay.speed, replay.colouring, replay.playing)
    refused = len(page.gate.refused)
    client.update(uuid(handle), value=value)
    wait_until(lambda: len(page.gate.refused) > refused)
    message = page.gate.refused[-1][1]
    assert message.startswith(says) and "\n" not in message, message
    time.sleep(0.1)
    assert handle.value == before
    assert (replay.time(), replay.speed, replay.colouring, replay.playing) == clock


def test_only_the_teacher_moves_the_replay(runs):
    replay, page = start([runs["blade"]], classroom=Classroom(TOKEN))
    clients = []
    try:
        for path in (f"/teacher/{TOKEN}", ""):
            clients.append(HostileClient(page.url + path))
            wait_until(lambda: len(page.server.get_clients()) == len(clients))
        teacher, student = clients
        before = len(page.gate.refused)
        for handle, value in ((page.time_slider, 0.1), (page.speed_slider, 5.0), (page.colouring_dd, "annuli"),
                              (page.play_btn, True)):
            student.update(uuid(handle), value=value)
        wait_until(lambda: len(page.gate.refused) == before + 4)
        assert all("read-only" in why for _, why in page.gate.refused[-4:])
        time.sleep(0.2)
        assert (replay.time(), replay.speed, replay.colouring, replay.playing) == (0.0, 1.0, "quadrants", False)
        teacher.update(uuid(page.time_slider), value=0.1)
        teacher.update(uuid(page.speed_slider), value=5.0)
        wait_until(lambda: replay.time() == 0.1 and replay.speed == 5.0)
        assert len(page.gate.refused) == before + 4
    finally:
        for client in clients:
            client.close()
        page.close()
        replay.close()


def test_two_runs_side_by_side_share_the_clock(runs):
    replay, page = start([runs["blade"], runs["disc"]])
    blade, disc = read_run(runs["blade"]), read_run(runs["disc"])
    try:
        assert page.names == ["blade", "disc"]
        assert page.views[1].cloud.position[0] == pytest.approx(SIDE_BY_SIDE_RADII * 0.02)
        assert [s["label"] for s in page.plot.series[1:]] == ["blade quadrants %", "blade annuli %",
                                                             "disc quadrants %", "disc annuli %"]
        for t in (0.0, 0.1, 0.155, replay.end_s):
            replay.seek(t)  # scrubbing moves both
            view = drawn_at(page, t)
            for snap, run, cloud in zip(view.scenes, (blade, disc), (v.cloud for v in page.views)):
                i = snap.status["frame"]
                assert run.times[i] <= t and (i == run.n_frames - 1 or run.times[i + 1] > t)
                np.testing.assert_array_equal(cloud.points, run.positions[i])
        assert len(page.plot.data) == 5 and len(page.plot.data[0]) > 5
        replay.seek(0.0)
        replay.set_speed(0.5)
        replay.play()  # playing: every view drawn shows both runs at the clock's time
        views = []
        sub = replay.subscribe(views.append)
        time.sleep(0.5)
        sub.close()
        assert len(views) >= 3
        for view in views:
            t = view.status["t"]
            for snap, run in zip(view.scenes, (blade, disc)):
                i = snap.status["frame"]
                assert run.times[i] <= t < (run.times[i + 1] if i + 1 < run.n_frames else np.inf)
    finally:
        page.close()
        replay.close()


def test_replay_of_a_missing_or_non_run_file_is_one_line(runs, tmp_path):
    import h5py

    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = 1
    (tmp_path / "notes.h5").write_text("not hdf5")
    for args, says in (((str(tmp_path / "gone.h5"),), f"run file '{tmp_path / 'gone.h5'}' not found"),
                       ((str(tmp_path / "notes.h5"),), "is not an HDF5 file"),
                       ((str(tmp_path / "other.h5"),), f"--replay: {tmp_path / 'other.h5'} is not a MixerLab run file"),
                       ((str(runs["blade"]),) * 3, "--replay takes one run file, or two to show side by side, not 3")):
        done = mixerlab("serve", "--replay", *args, timeout=120)
        assert done.returncode == 2, done.stderr
        line, = done.stderr.strip().splitlines()
        assert says in line, line
    done = mixerlab("serve", "smoke", "--replay", str(runs["blade"]), timeout=120)
    assert done.returncode == 2 and "give no preset with it" in done.stderr
