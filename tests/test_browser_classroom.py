"""The lab in a classroom, in a real browser: one teacher's page and two students' pages at once
(Debian chromium driven by playwright). The students' clicks change nothing, the teacher's do, and
every page draws the chart's lines. With MIXERLAB_SCREENSHOTS=DIR the pages' screenshots are kept
in DIR (docs/classroom/ holds the ones docs/CLASSROOM.md shows)."""
from __future__ import annotations

import contextlib
import io
import os
import time
from pathlib import Path

import numpy as np
import pytest

from tests.test_browser import CHROMIUM, FLAGS, SMOKE, STROKES, chart_pixels, free_port, particle_pixels

sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
Image = pytest.importorskip("PIL.Image", reason="Pillow is needed to read the screenshot")
pytestmark = [pytest.mark.browser, pytest.mark.slow,
              pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"{CHROMIUM} is missing")]

TOKEN = "classroom-browser-test-token-0123456789"


@pytest.fixture(scope="module")
def room():
    """A classroom lab and three pages: the teacher's (its URL carries the token) and two students'."""
    from mixerlab.lab.classroom import Classroom
    from mixerlab.lab.serve import serve

    out = io.StringIO()
    lab = serve(SMOKE, port=free_port(), overrides=["protocol.settle_s=0.01"], bed_cache=None, block=False,
                wait_ready=120, out=out, classroom=Classroom(TOKEN), publish_hz=4.0)  # three software-rendered pages
    teacher_url = next(line.strip() for line in out.getvalue().splitlines() if TOKEN in line)
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
        pages = {}
        for name, url in (("teacher", teacher_url), ("student 1", lab.url), ("student 2", lab.url)):
            page = browser.new_context(viewport={"width": 900, "height": 620}).new_page()
            page.set_default_timeout(120_000)  # three pages of software WebGL on two cores
            page.goto(url)
            page.wait_for_function("() => [...document.querySelectorAll('canvas')].some((c) => c.width > 100)")
            pages[name] = page
        yield lab, pages
        browser.close()
    lab.close()


POINT = """([what, fraction]) => {
  const label = [...document.querySelectorAll('label')].find((l) => l.textContent.includes('Speed (rpm)'));
  const owner = what === 'rpm' ? document.getElementById(label.htmlFor)
    : [...document.querySelectorAll('button')].find((b) => b.textContent.trim() === 'Pause');
  const el = what === 'rpm' ? owner.querySelector('.mantine-Slider-track') : owner;
  el.scrollIntoView({block: 'center'});
  const r = el.getBoundingClientRect();
  const x = r.x + fraction * r.width, y = r.y + 0.5 * r.height;
  return owner.contains(document.elementFromPoint(x, y)) ? {x, y} : null;
}"""


def click(page, what: str, fraction: float = 0.5) -> None:
    """Click the rpm slider's track at `fraction` of its length (0..300 rpm), or the Pause button, as a
    user's mouse would, at a point the page's hit test gives to that control. The point is read in
    one round trip, without playwright's actionability waits (each waits for animation frames,
    about a second apiece on three software-rendered pages); so the layout may still move before the
    click lands (in CI a student's slider click once landed on "Recolour now"), and callers check
    on the server what the click did."""
    for _ in range(40):
        point = page.evaluate(POINT, [what, fraction])
        if point is not None:
            page.mouse.click(point["x"], point["y"])
            return
        page.wait_for_timeout(250)
    raise AssertionError(f"no point of the {what} control was on top in 10 s")


def refused(lab, page, what: str, name: str, fraction: float = 0.5) -> None:
    """Click `what` on a student's page until the server has refused a change of the control `name`
    (up to three clicks, 10 s each)."""
    for _ in range(3):
        seen = len(lab.server.gate.refused)
        click(page, what, fraction)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if any(why.startswith(f"{name}: ") for _, why in lab.server.gate.refused[seen:]):
                return
            page.wait_for_timeout(200)
    raise AssertionError(f"three clicks on {what} never reached the server as {name}: {lab.server.gate.refused}")


WATCH = """() => {
  window.toldReadOnly = false;
  new MutationObserver((changes) => {
    if (changes.some((c) => [...c.addedNodes].some((n) => (n.textContent || '').includes('read-only'))))
      window.toldReadOnly = true;
  }).observe(document.body, {childList: true, subtree: true});
}"""


def keep(page, name: str) -> None:
    folder = os.environ.get("MIXERLAB_SCREENSHOTS")
    if folder:
        Path(folder).mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(Path(folder) / f"{name.replace(' ', '-')}.png"))


def test_students_cannot_move_the_controls_and_the_teacher_can(room):
    lab, pages = room
    ctrl = lab.controller
    deadline = time.monotonic() + 60
    while len(lab.server.server.get_clients()) < 3:  # a page's websocket may still be connecting
        assert time.monotonic() < deadline, f"{len(lab.server.server.get_clients())} of 3 pages connected"
        pages["teacher"].wait_for_timeout(200)
    assert len(lab.server.server.get_clients()) == 3
    start = ctrl.latest().status["target_rpm"]
    for name in ("student 1", "student 2"):
        pages[name].evaluate(WATCH)  # the refusal's notification closes after 6 s: note it when it comes
        refused(lab, pages[name], "rpm", "rpm", 0.9)
        refused(lab, pages[name], "pause", "Pause")
        pages[name].wait_for_function("() => window.toldReadOnly", timeout=60_000)  # told, on that page (slow under load)
    pages["teacher"].wait_for_timeout(1000)
    status = ctrl.latest().status
    assert status["target_rpm"] == start and status["phase"] == "running" and not ctrl.pending()
    for _ in range(3):  # the teacher's click: 60 rpm (a click the layout moved away from the slider again)
        click(pages["teacher"], "rpm", 0.2)
        with contextlib.suppress(TimeoutError):
            snap = ctrl.wait_for(lambda s: s.status["target_rpm"] != start, 10)
            break
    else:
        raise AssertionError(f"three teacher's clicks left the rpm at {start}")
    assert 45 <= snap.status["target_rpm"] <= 75


def test_every_page_draws_the_particles_and_the_chart_lines(room):
    lab, pages = room
    lab.controller.recolour()
    pages["teacher"].wait_for_timeout(6000)  # a few points of % mixed after the recolour
    for name, page in pages.items():
        deadline = time.monotonic() + 90  # a software-rendered page may still be drawing its first frames
        while (coloured := particle_pixels(page.screenshot())[0]) <= 2000 and time.monotonic() < deadline:
            page.wait_for_timeout(1000)
        assert coloured > 2000, f"{name}: only {coloured} particle-coloured pixels after 90 s"
        img = chart_pixels(page)
        for series, rgb in STROKES.items():
            drawn = int((np.linalg.norm(img - np.array(rgb, float), axis=-1) < 40).sum())
            assert drawn > 100, f"{name}: only {drawn} pixels of the {series} line in the chart"
        keep(page, name)
