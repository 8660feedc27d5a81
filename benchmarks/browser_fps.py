"""Frames per second delivered to a browser page, and the simulation's steps/s and real-time factor.

    .venv/bin/python benchmarks/browser_fps.py                 # classroom and a 30 000-particle case
    .venv/bin/python benchmarks/browser_fps.py --cases classroom --seconds 10
    .venv/bin/python benchmarks/browser_fps.py --cases classroom --clients 1 3 10   # a class of pages

Each case starts the lab in this process (mixerlab.lab.serve.serve, block=False), waits for the
settled bed (the bed cache in .cache/beds makes later runs start at once), connects N pages of one
headless Debian chromium (PyPI playwright, no browser download; each page its own context, as
separate laptops) and measures, over --seconds of wall time:
  page fps    websocket messages carrying a particle update received by a page, per second (the
              mean over the N pages, and the slowest page)
              (messages at least N*12 bytes: the float32 positions of N particles)
  drawn fps   snapshots the server drew (point cloud + impeller + status in one atomic update)
  steps/s     time steps per wall second; real-time factor = simulated s per wall s
Prints a table. No timing asserts: this is a measurement. Needs /usr/bin/chromium.
"""
from __future__ import annotations

import argparse
import io
import socket
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]

# name -> (preset, overrides). The 30 000-particle case is the classroom mixer with 2 mm spheres
# (the same 25 mm bed needs ~8x as many); its short settle leaves the bed not quite at rest.
CASES = {
    "classroom": ("presets/classroom.toml", []),
    "30k": ("presets/classroom.toml", ["particles.diameter_min_m=0.0019", "particles.diameter_max_m=0.0021",
                                       "particles.count=30000", "protocol.settle_s=0.05"]),
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def measure(name: str, seconds: float, settle_timeout: float, clients: int = 1) -> dict:
    from playwright.sync_api import sync_playwright

    from mixerlab.lab.serve import serve

    preset, overrides = CASES[name]
    t0 = time.perf_counter()
    lab = serve(ROOT / preset, port=free_port(), overrides=overrides, block=False, wait_ready=settle_timeout,
                out=io.StringIO())
    ready_s = time.perf_counter() - t0
    try:
        ctrl, server = lab.controller, lab.server
        n = ctrl.latest().status["n"]
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
            pages, big = [], []
            for k in range(clients):
                page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
                frames = []
                page.on("websocket", lambda ws, frames=frames: ws.on(
                    "framereceived", lambda payload: frames.append(time.monotonic()) if len(payload) >= 12 * n else None))
                page.goto(lab.url)
                page.wait_for_function("() => [...document.querySelectorAll('canvas')].some((c) => c.width > 100)",
                                       timeout=300_000)  # the 3-D view's canvas, drawn
                pages.append(page)
                big.append(frames)
            pages[0].wait_for_timeout(3000)  # warm up: first cloud, shaders
            before = ctrl.latest().status
            drawn0, frames0, w0 = server.drawn, [len(f) for f in big], time.monotonic()
            pages[0].wait_for_timeout(1000 * seconds)  # playwright delivers the pages' events while it waits
            w1 = time.monotonic()
            after = ctrl.latest().status
            drawn1, frames1 = server.drawn, [len(f) for f in big]
            browser.close()
        wall = w1 - w0
        fps = [(b - a) / wall for a, b in zip(frames0, frames1)]
        return {
            "case": name, "n": n, "clients": clients, "ready_s": ready_s,
            "page_fps": sum(fps) / len(fps), "slowest_fps": min(fps), "drawn_fps": (drawn1 - drawn0) / wall,
            "steps_s": (after["steps"] - before["steps"]) / wall, "rtf": (after["t"] - before["t"]) / wall,
            "draw_ms": 1e3 * sum(server.draw_times) / max(1, len(server.draw_times)),
            "dt_us": 1e6 * after["dt"], "rpm": after["rpm"],
        }
    finally:
        lab.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--seconds", type=float, default=10.0, help="measuring window per case [s of wall time]")
    ap.add_argument("--settle-timeout", type=float, default=1800.0, help="longest wait for the settled bed [s]")
    ap.add_argument("--clients", type=int, nargs="+", default=[1], help="pages connected at once (one row each)")
    args = ap.parse_args(argv)
    if not Path(CHROMIUM).exists():
        print(f"{CHROMIUM} is missing: apt-get install chromium", file=sys.stderr)
        return 2
    rows = [measure(name, args.seconds, args.settle_timeout, k) for name in args.cases for k in args.clients]
    head = f"{'case':<10} {'particles':>9} {'pages':>5} {'page fps':>9} {'slowest':>8} {'drawn fps':>9} {'steps/s':>9} " \
           f"{'real-time':>9} {'dt [us]':>8} {'draw ms':>8} {'ready s':>8}"
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['case']:<10} {r['n']:>9d} {r['clients']:>5d} {r['page_fps']:>9.1f} {r['slowest_fps']:>8.1f} "
              f"{r['drawn_fps']:>9.1f} {r['steps_s']:>9.0f} "
              f"{r['rtf']:>9.4f} {r['dt_us']:>8.2f} {r['draw_ms']:>8.2f} {r['ready_s']:>8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
