"""Frames per second of `mixerlab serve --replay` for paper-size runs (130 000 spheres), one run or two side by side.

    .venv/bin/python benchmarks/replay_fps.py                       # 1 websocket client, the default rows
    .venv/bin/python benchmarks/replay_fps.py --clients 3 --client chromium --seconds 20

The paper's run files are hours of simulation, so the runs replayed are synthetic: written once (into
--run-dir, reused after) by the project's own RunWriter from made-up frames with the paper presets'
parameters (paper-blade-quadrants, paper-disc-quadrants at particles.count = --particles): a 25 mm bed
in the 140 mm shell, at rest for 1 s, then turning at 100 rpm with a speed that falls with height, so
the quadrants mix; frames every 0.05 s as the paper presets write them, recolour at 1.5 s.

Each row starts a lab.replay.Replay and its page (app.replay.ReplayServer) in this process, connects
--clients pages, waits until the % mixed curve is measured (the column `curve s`), then plays (from the
start again whenever it ends) and measures over --seconds of wall time:
  drawn fps    views the server drew (the page's own counter: positions, impeller, slider, status)
  new frames/s position arrays sent (per run: 1.56 MB of float32 for 130 000 spheres)
  page fps     websocket messages of at least N*12 bytes (one run's positions; side by side one message
               carries both) a client received, per second
  MB/s         bytes a client received per second
  draw ms      mean wall time of one draw on the server
Clients: `websocket` (default: a plain websocket speaking viser's protocol that reads every message,
as a page does, but draws nothing) or `chromium` (headless Debian chromium through PyPI playwright,
like benchmarks/browser_fps.py; its software WebGL draws the points). No timing asserts: this is a
measurement; it prints a table.
"""
from __future__ import annotations

import argparse
import math
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
FRAME_S, SETTLE_S, RECOLOUR_S = 0.05, 1.0, 1.5  # the synthetic runs' frame interval, rest and recolour [s]
# name -> (runs, speed [x real time], draw cap [1/s]): the capped real-time replay, the server's ceiling
# (10x: every draw is a new frame; cap 60), and blade and disc side by side
ROWS = {"1 run": (("blade",), 1.0, 15.0), "1 run, uncapped": (("blade",), 10.0, 60.0),
        "side by side": (("blade", "disc"), 1.0, 15.0)}


def write_synthetic_run(path: Path, impeller: str, n: int, seconds: float) -> None:
    """A run file of n spheres over `seconds` [s] with the paper preset's parameters (see the module doc)."""
    from mixerlab.io import RunWriter
    from mixerlab.model.frame import Frame
    from mixerlab.protocol.schedule import FILL, RECOLOUR, RUN, SETTLE, SPINUP
    from mixerlab.settings.config import Config
    from mixerlab.settings.presets import PRESET_DIR

    config = Config.from_toml(PRESET_DIR / f"paper-{impeller}-quadrants.toml", [f"particles.count={n}"])
    R, d = config.shell.radius_m, config.particles.diameter_max_m
    depth = n * math.pi / 6 * d**3 / (0.6 * math.pi * R**2)  # the bed at a solids fraction of 0.6
    rng = np.random.default_rng(1)
    r0, phi0, z = (R - d) * np.sqrt(rng.random(n)), 2 * math.pi * rng.random(n), depth * rng.random(n)
    omega = 2 * math.pi * config.impeller.rpm / 60.0
    radius = np.full(n, 0.5 * d, np.float32)
    zeros = np.zeros((n, 3), np.float32)
    tmp = path.with_name(f".{path.name}.part")
    with RunWriter(tmp, radius=radius, parameters=config.to_dict(), provenance={"synthetic": True},
                   observables=["stage"], overwrite=True) as writer:
        for k in range(int(round(seconds / FRAME_S)) + 1):
            t = k * FRAME_S
            turned = omega * max(0.0, t - SETTLE_S)
            phi = phi0 + turned * (1.0 - 0.8 * z / depth) * (0.6 if impeller == "disc" else 1.0)
            r = np.clip(r0 * (1.0 + 0.15 * np.sin(3 * phi0 + 0.3 * turned)), 0.0, R - d)
            x = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1).astype(np.float32)
            stage = FILL if k == 0 else SETTLE if t <= SETTLE_S else SPINUP if t < RECOLOUR_S - 1e-9 else \
                RECOLOUR if abs(t - RECOLOUR_S) < 1e-9 else RUN
            writer.write_frame(Frame(t=t, step=k, x=x, v=zeros, omega=zeros, radius=radius,
                                     labels=np.full(n, -1, np.int32), impeller_angle=turned,
                                     rpm=config.impeller.rpm if t > SETTLE_S else 0.0), {"stage": float(stage)})
    tmp.replace(path)


class WebsocketClient:
    """A page without a browser: viser's protocol over a plain websocket, every message read, nothing drawn."""

    def __init__(self, url: str, big: int):
        import msgspec
        import viser
        from websockets.sync.client import connect

        self.big, self.frames, self.bytes = big, 0, 0
        self.ws = connect(url.replace("http://", "ws://"), subprotocols=[f"viser-v{viser.__version__}"],
                          max_size=None, open_timeout=60, ping_interval=None)
        self.ws.send(msgspec.msgpack.encode({
            "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.2, -0.3, 0.2], "fov": 1.0,
            "near": 0.001, "far": 10.0, "image_height": 800, "image_width": 1280, "look_at": [0.0, 0.0, 0.0],
            "up_direction": [0.0, 0.0, 1.0]}))
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        try:
            for message in self.ws:
                self.bytes += len(message)
                self.frames += len(message) >= self.big
        except Exception:  # noqa: BLE001 - closed
            pass

    def counts(self) -> tuple[int, int]:
        return self.frames, self.bytes

    def close(self) -> None:
        self.ws.close()


class ChromiumClients:
    """n headless chromium pages on the URL, counting the websocket messages they receive."""

    def __init__(self, url: str, n: int, big: int):
        from playwright.sync_api import sync_playwright

        self._p = sync_playwright().start()
        self.browser = self._p.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
        self.pages, self._counts = [], []
        for _ in range(n):
            page = self.browser.new_page(viewport={"width": 1280, "height": 800})
            count = [0, 0]
            page.on("websocket", lambda ws, c=count: ws.on("framereceived", lambda payload, c=c: (
                c.__setitem__(0, c[0] + (len(payload) >= big)), c.__setitem__(1, c[1] + len(payload)))))
            page.goto(url)
            page.wait_for_selector("canvas", timeout=120_000)
            self.pages.append(page)
            self._counts.append(count)

    def wait(self, seconds: float) -> None:
        self.pages[0].wait_for_timeout(1000 * seconds)  # playwright delivers the pages' events while it waits

    def counts(self) -> list[tuple[int, int]]:
        return [tuple(c) for c in self._counts]

    def close(self) -> None:
        self.browser.close()
        self._p.stop()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def measure(name: str, paths: list[Path], n: int, args) -> dict:
    from mixerlab.app.replay import ReplayServer
    from mixerlab.lab import Replay

    _, speed, draw_hz = ROWS[name]
    replay = Replay([str(p) for p in paths], play=False, speed=speed, draw_hz=draw_hz)
    t0 = time.perf_counter()
    while not all(rec.curve_done for rec in replay.recordings):
        time.sleep(0.1)
    curve_s = time.perf_counter() - t0
    page = ReplayServer(replay, port=free_port())
    big = 12 * n
    browsers, clients = None, []
    try:
        if args.client == "chromium":
            browsers = ChromiumClients(page.url, args.clients, big)
            sleep, counts = browsers.wait, browsers.counts
        else:
            clients = [WebsocketClient(page.url, big) for _ in range(args.clients)]
            sleep, counts = time.sleep, lambda: [c.counts() for c in clients]
        sleep(2.0)
        replay.play()
        sleep(2.0)  # warm up
        drawn0, sent0, c0, w0 = page.drawn, sum(v.points_sent for v in page.views), counts(), time.monotonic()
        while time.monotonic() - w0 < args.seconds:
            sleep(0.1)
            if not replay.playing:
                replay.play()  # from the start again
        wall = time.monotonic() - w0
        drawn1, sent1, c1 = page.drawn, sum(v.points_sent for v in page.views), counts()
        per_client = [((f1 - f0) / wall, (b1 - b0) / wall / 1e6) for (f0, b0), (f1, b1) in zip(c0, c1)]
        return {"case": name, "runs": len(paths), "n": n, "clients": args.clients, "speed": speed, "cap": draw_hz,
                "drawn_fps": (drawn1 - drawn0) / wall, "sent_s": (sent1 - sent0) / wall,
                "page_fps": float(np.mean([p[0] for p in per_client])), "mb_s": float(np.mean([p[1] for p in per_client])),
                "draw_ms": 1e3 * float(np.mean(page.draw_times)), "curve_s": curve_s}
    finally:
        if browsers is not None:
            browsers.close()
        for c in clients:
            c.close()
        page.close()
        replay.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", nargs="+", default=list(ROWS), choices=list(ROWS))
    ap.add_argument("--clients", type=int, default=1, help="pages connected at once (default 1)")
    ap.add_argument("--client", choices=("websocket", "chromium"), default="websocket")
    ap.add_argument("--particles", type=int, default=130_000)
    ap.add_argument("--run-seconds", type=float, default=6.0, help="simulated time of the synthetic runs [s]")
    ap.add_argument("--seconds", type=float, default=10.0, help="measuring window per row [s of wall time]")
    ap.add_argument("--run-dir", type=Path, default=Path("/tmp/mixerlab-replay-bench"))
    args = ap.parse_args(argv)
    if args.client == "chromium" and not Path(CHROMIUM).exists():
        print(f"{CHROMIUM} is missing: apt-get install chromium", file=sys.stderr)
        return 2
    args.run_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for impeller in ("blade", "disc"):
        paths[impeller] = args.run_dir / f"synthetic-{impeller}-{args.particles}-{args.run_seconds:g}s.h5"
        if not paths[impeller].exists():
            t0 = time.perf_counter()
            write_synthetic_run(paths[impeller], impeller, args.particles, args.run_seconds)
            print(f"wrote {paths[impeller]} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    rows = [measure(name, [paths[k] for k in ROWS[name][0]], args.particles, args) for name in args.rows]
    head = (f"{'case':<16} {'runs':>4} {'particles':>9} {'clients':>7} {'speed':>5} {'cap':>4} {'drawn fps':>9} "
            f"{'new frames/s':>12} {'page fps':>8} {'MB/s':>6} {'draw ms':>7} {'curve s':>7}")
    print(f"client: {args.client}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['case']:<16} {r['runs']:>4d} {r['n']:>9d} {r['clients']:>7d} {r['speed']:>5g} {r['cap']:>4g} "
              f"{r['drawn_fps']:>9.1f} {r['sent_s']:>12.1f} {r['page_fps']:>8.1f} {r['mb_s']:>6.1f} "
              f"{r['draw_ms']:>7.1f} {r['curve_s']:>7.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
