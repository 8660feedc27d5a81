"""A real browser on the lab: Debian chromium driven by PyPI playwright (no browser download).

The server and its controller run in this process (threads), so the test reads the simulation's
state straight from the controller while it drives the page through the DOM. Skipped, with the
reason, when /usr/bin/chromium or playwright is missing.
"""
from __future__ import annotations

import base64
import io
import math
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SMOKE = Path(__file__).resolve().parent.parent / "presets" / "smoke.toml"
pytestmark = [pytest.mark.browser, pytest.mark.slow]

if not Path(CHROMIUM).exists():
    pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install playwright)")
Image = pytest.importorskip("PIL.Image", reason="Pillow is needed to read the screenshot")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def lab():
    from mixerlab.lab.serve import serve

    # smoke: ~430 particles, so the software WebGL of headless chromium keeps up
    lab = serve(SMOKE, port=free_port(), overrides=["protocol.settle_s=0.01"], bed_cache=None, block=False,
                wait_ready=120, out=io.StringIO())
    yield lab
    lab.close()


@pytest.fixture(scope="module")
def page(lab):
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
        page = browser.new_page(viewport={"width": 1200, "height": 800})
        page.ws_frames = []
        page.on("websocket", lambda ws: ws.on("framereceived", lambda payload: page.ws_frames.append(time.monotonic())))
        page.goto(lab.url)
        page.wait_for_selector("canvas", timeout=60_000)
        yield page
        browser.close()


PALETTE = np.array([[230, 57, 70], [252, 191, 73], [42, 157, 143], [69, 123, 157]], float)  # app.server QUADRANT_COLOURS


def particle_pixels(png: bytes) -> tuple[int, float]:
    """(pixels close to a quadrant colour, std of the grey levels) in the 3-D view left of the panel."""
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), float)
    view = img[100:700, 250:780]  # the mixer sits in the middle of the canvas, the panel is on the right
    d = np.linalg.norm(view[:, :, None, :] - PALETTE[None, None], axis=-1).min(axis=-1)
    return int((d < 45).sum()), float(view.mean(axis=-1).std())


def control(page, label: str):
    """The GUI element viser labels `label` (its <label for=...> names the element's id)."""
    target = page.locator("label", has_text=label).first.get_attribute("for")
    return page.locator(f'[id="{target}"]')


def test_page_shows_the_particles(page):
    deadline = time.monotonic() + 60
    while True:
        coloured, spread = particle_pixels(page.screenshot())
        if coloured > 2000 or time.monotonic() > deadline:
            break
        time.sleep(1)
    assert coloured > 2000, f"only {coloured} particle-coloured pixels: the canvas looks blank"
    assert spread > 10.0
    assert page.locator("text=% mixed vs revolutions since recolour").count() == 1
    n0 = len(page.ws_frames)
    page.wait_for_timeout(2000)  # (playwright delivers page events while it waits, not in time.sleep)
    assert len(page.ws_frames) - n0 >= 10  # the page keeps receiving frames


def test_rpm_slider_and_impeller_dropdown_drive_the_simulation(lab, page):
    ctrl, server = lab.controller, lab.server
    old = ctrl.latest().status["target_rpm"]

    # move the rpm slider: click on its track at 80 % (0..300 rpm -> 240)
    track = control(page, "Speed (rpm)").locator(".mantine-Slider-track")
    box = track.bounding_box()
    page.mouse.click(box["x"] + 0.8 * box["width"], box["y"] + 0.5 * box["height"])
    snap = ctrl.wait_for(lambda s: s.status["target_rpm"] != old, 30)
    rpm = snap.status["target_rpm"]
    assert 225 <= rpm <= 255, rpm

    # switch the impeller through the dropdown
    control(page, "Impeller").click()
    page.get_by_role("option", name="disc").click()
    ctrl.wait_for(lambda s: s.status["impeller"] == "disc" and s.status["rpm"] == rpm, 60)  # switched, spun up
    assert type(ctrl.sim.scene.impeller).__name__ == "Disc"

    # the drawn impeller turns at the new rate: angle sent to the page against simulated time
    def sample():  # under the server's lock: the angle and the time come from the same drawn snapshot
        with server._lock:
            snap = server.last_drawn
            return snap.frame.t, server.drawn_angle, snap.status

    deadline = time.monotonic() + 30  # the page draws the switched scene a little after the controller has it
    while not (server.last_drawn.status["impeller"] == "disc" and server.last_drawn.status["rpm"] == rpm):
        assert time.monotonic() < deadline, "the page never drew the disc at the new rpm"
        time.sleep(0.1)
    time.sleep(1.0)
    t0, a0, st0 = sample()
    deadline = time.monotonic() + 30
    while True:
        time.sleep(0.5)
        t1, a1, st1 = sample()
        if t1 - t0 > 0.02 or time.monotonic() > deadline:
            break
    assert st0["impeller"] == st1["impeller"] == "disc" and st1["rpm"] == rpm
    expected = rpm * 2 * math.pi / 60.0
    rate = (a1 - a0) / (t1 - t0)
    assert rate == pytest.approx(expected, rel=0.02)
    # and the impeller mesh the page draws follows that angle
    with server._lock:
        w, _, _, z = server._impeller.wxyz
        drawn = server.drawn_angle
    assert abs(math.remainder(2 * math.atan2(z, w) - drawn, 2 * math.pi)) < 1e-3


CHART = """() => {
    const c = Object.values(window.__viserTestpoints.uplots)[0].chart;  // viser's testpoint: the uPlot object
    return {data: c.data.map((a) => Array.from(a, (v) => (Number.isFinite(v) ? v : null))),
            x: [c.scales.x.min, c.scales.x.max]};
}"""
STROKES = {"quadrants": (230, 57, 70), "annuli": (69, 123, 157)}  # app.server's series colours


def chart_pixels(page) -> np.ndarray:
    """The mixing chart's own pixels (RGB floats), read from its canvas: what uPlot drew, without
    waiting for a composited frame (an element screenshot of a software-rendered page took 10-40 s)."""
    url = page.evaluate("() => document.querySelector('.uplot-container canvas').toDataURL('image/png')")
    png = base64.b64decode(url.split(",", 1)[1])
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), float)


def test_mixing_chart_draws_both_curves_after_a_rebuild_and_a_recolour(lab, page):
    ctrl, server = lab.controller, lab.server
    ctrl.set_impeller("blade")
    ctrl.wait_for(lambda s: s.status["impeller"] == "blade", 60)

    # rebuild, and hold the new bed in settling (chunks of the same steps) until the page has drawn
    # its empty curve: an empty chart once left uPlot's x scale NaN for good (no line, no ticks)
    hold, real_chunk = threading.Event(), ctrl._chunk

    def chunk(n, ramp=True):
        if ctrl.phase == "settling":
            if ctrl.sim.steps > 0:
                hold.wait(120)
            n = min(n, 10)
        real_chunk(n, ramp)

    ctrl._chunk = chunk
    try:
        geometry = ctrl.latest().geometry_id
        ctrl.rebuild(count=0)
        deadline = time.monotonic() + 60
        while not (server.last_drawn.geometry_id > geometry and server.last_drawn.status["phase"] == "settling"):
            assert time.monotonic() < deadline, "the page never drew the settling bed"
            time.sleep(0.05)
        page.wait_for_function("() => Object.values(window.__viserTestpoints.uplots)[0].chart.data[0].length <= 1",
                               timeout=60_000)  # (a busy machine's software WebGL lags seconds)
        page.wait_for_timeout(500)
    finally:
        hold.set()
        del ctrl._chunk
    ctrl.wait_for(lambda s: s.status["phase"] == "running" and s.geometry_id > geometry, 60)

    recolours = [key for _, key in ctrl.applied].count("recolour")
    page.get_by_role("button", name="Recolour now").click()
    deadline = time.monotonic() + 90
    while True:
        chart = page.evaluate(CHART)
        revs = chart["data"][0]
        if (len(revs) >= 8 and revs[0] == 0.0 and revs[-1] >= 1.5) or time.monotonic() > deadline:
            break
        page.wait_for_timeout(500)
    revs, *series = chart["data"]
    assert [key for _, key in ctrl.applied].count("recolour") == recolours + 1  # the button recoloured
    assert len(revs) >= 8 and revs[0] == 0.0 and revs[-1] >= 1.5, chart  # restarted at the recolour
    lo, hi = chart["x"]
    assert lo is not None and hi is not None and lo <= 0.0 and hi >= revs[-1] - 1e-9, chart["x"]  # the x axis spans it
    for name, values in zip(STROKES, series):
        assert None not in values, (name, values)
        assert max(values[len(values) // 2:]) > values[0] + 5.0, (name, values)  # mixing rises after the recolour

    img = chart_pixels(page)
    for name, rgb in STROKES.items():
        drawn = int((np.linalg.norm(img - np.array(rgb, float), axis=-1) < 40).sum())
        assert drawn > 150, f"{name}: only {drawn} pixels of its line colour in the chart"
