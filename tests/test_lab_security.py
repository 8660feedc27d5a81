"""The lab trusts no value from a browser: crafted messages, sent as a hostile client would send them
(a plain websocket speaking viser's protocol: msgpack, one camera message, then GUI updates), are
refused on the server, told to that client only, and change nothing; no file outside the preset
allow-list is ever opened."""
from __future__ import annotations

import math
import socket
import sys
import threading
import time
from pathlib import Path

import msgspec
import pytest
import viser
from websockets.sync.client import connect

from mixerlab.app.server import LabServer
from mixerlab.lab.controller import Controller
from mixerlab.lab.serve import PRESET_DIR, shipped_presets

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)

OPENED: list[str] = []   # every path opened in this process while WATCH is set (an audit hook)
WATCH: list[str] = []


def _audit(event: str, args) -> None:
    if event == "open" and WATCH and isinstance(args[0], (str, bytes, Path)):
        path = str(args[0])
        if any(w in path for w in WATCH):
            OPENED.append(path)


sys.addaudithook(_audit)


class HostileClient:
    """A websocket client speaking viser's wire protocol by hand (no browser, no viser client code)."""

    def __init__(self, url: str):
        self.ws = connect(url.replace("http://", "ws://"), subprotocols=[f"viser-v{viser.__version__}"],
                          max_size=None, open_timeout=30, ping_interval=None)
        self.received = 0
        self.closed = threading.Event()
        threading.Thread(target=self._drain, daemon=True).start()  # read what the server sends, as a page does
        self.send({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, -0.1, 0.1],
                   "fov": 1.0, "near": 0.001, "far": 10.0, "image_height": 480, "image_width": 640,
                   "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0]})

    def _drain(self) -> None:
        try:
            for _ in self.ws:
                self.received += 1
        except Exception:  # noqa: BLE001 - closed by the server
            pass
        self.closed.set()

    def send(self, message: dict) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def update(self, uuid: str, **updates) -> None:
        self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": updates})

    def close(self) -> None:
        self.ws.close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A running lab on the smoke preset, and one hostile client connected to it."""
    ctrl = Controller(PRESET_DIR / "smoke.toml", presets=shipped_presets(), bed_cache=None)
    server = LabServer(ctrl, port=free_port())  # not 8080: test_serve holds that one
    ctrl.wait_for(lambda s: s.status["phase"] == "running", 180)
    client = HostileClient(server.url)
    wait_until(lambda: len(server.server.get_clients()) == 1)
    evil = tmp_path_factory.mktemp("outside") / "evil.toml"
    evil.write_text((PRESET_DIR / "smoke.toml").read_text().replace('name = "smoke"', 'name = "evil"'))
    yield server, ctrl, client, evil
    client.close()
    server.close()
    ctrl.close()


def _refused_after(server: LabServer, send) -> str:
    """Send, then return the one-line refusal the gate recorded for it."""
    before = len(server.gate.refused)
    send()
    wait_until(lambda: len(server.gate.refused) > before)
    message = server.gate.refused[-1][1]
    assert "\n" not in message
    return message


def _uuid(handle) -> str:
    return handle._impl.uuid


@pytest.mark.parametrize("value", ["../../../../etc/passwd", "../evil", "/etc/hostname", "evil", "smoke.toml",
                                   "presets/smoke.toml", 7, None, ["smoke"]])
def test_a_preset_outside_the_allow_list_is_refused(lab, value):
    server, ctrl, client, evil = lab
    value = str(evil) if value == "evil" else value
    message = _refused_after(server, lambda: client.update(_uuid(server.preset_dd), value=value))
    assert message.startswith("preset = "), message
    assert "allowed" in message and "smoke" in message
    assert server.preset_dd.value == "smoke"
    assert not ctrl.pending()


def test_rebuild_after_a_crafted_preset_opens_no_file_outside_the_allow_list(lab):
    """The attack as it worked before: name a file in the dropdown, then click Rebuild."""
    server, ctrl, client, evil = lab
    WATCH[:] = [evil.name, "passwd"]
    try:
        refused, builds = len(server.gate.refused), ctrl.timings.get("build_s")
        client.update(_uuid(server.preset_dd), value=str(evil))
        client.update(_uuid(server.rebuild_btn), value=True)  # taken in order, after the update
        wait_until(lambda: ctrl.timings.get("build_s") is not builds and ctrl.latest().status["phase"] == "running", 300)
        assert OPENED == []
        assert ctrl.latest().status["preset"] == "smoke"  # rebuilt from the allowed preset
        assert len(server.gate.refused) == refused + 1
    finally:
        WATCH.clear()


NAN = float("nan")


@pytest.mark.parametrize("control, value, says", [
    ("count_num", 10**12, "particles = 1000000000000: must be a whole number in 0..200000"),
    ("count_num", -5, "particles = -5"),
    ("count_num", 2.5, "particles = 2.5"),
    ("count_num", "100", "particles = '100'"),
    ("count_num", True, "particles = True"),
    ("quality_slider", 1e-12, "dt/t_c = 1e-12: must be in 0.01..0.125"),
    ("quality_slider", NAN, "dt/t_c = nan: must be a finite number"),
    ("quality_slider", 0.5, "dt/t_c = 0.5: must be in 0.01..0.125"),
    ("rpm_slider", 1e308, "rpm = 1e+308: must be in 0..300"),
    ("rpm_slider", NAN, "rpm = nan: must be a finite number"),
    ("rpm_slider", -10, "rpm = -10: must be in 0..300"),
    ("rpm_slider", "120", "rpm = '120': must be a finite number"),
    ("impeller_dd", "../../x", "impeller = '../../x': allowed blade, disc"),
    ("colouring_dd", 5, "colouring = 5: allowed quadrants, annuli, layers"),
])
def test_a_bad_value_is_refused_with_one_line_and_changes_nothing(lab, control, value, says):
    server, ctrl, client, _ = lab
    handle = getattr(server, control)
    before = handle.value
    message = _refused_after(server, lambda: client.update(_uuid(handle), value=value))
    assert message.startswith(says), message
    time.sleep(0.1)
    same = (math.isnan(before) and math.isnan(handle.value)) if isinstance(before, float) and math.isnan(before) \
        else handle.value == before
    assert same, (handle.value, before)
    assert not ctrl.pending()


def test_an_unknown_control_another_property_or_an_unused_message_is_refused(lab):
    server, ctrl, client, _ = lab
    assert "no control" in _refused_after(server, lambda: client.update("not-a-uuid", value=1))
    message = _refused_after(server, lambda: client.update(_uuid(server.rpm_slider), max=1e9))
    assert message == "rpm: only its value may change, not max"
    assert server.rpm_slider.max == 300
    message = _refused_after(server, lambda: client.update(_uuid(server.rebuild_btn), value=True, disabled=False))
    assert "not disabled" in message
    # a share-URL request would make the server open a public tunnel
    assert "ShareUrlRequest" in _refused_after(server, lambda: client.send({"type": "ShareUrlRequest"}))
    assert not ctrl.pending()


def test_a_good_value_still_goes_through_and_is_applied(lab):
    server, ctrl, client, _ = lab
    refused = len(server.gate.refused)
    client.update(_uuid(server.rpm_slider), value=42)
    wait_until(lambda: ctrl.latest().status["target_rpm"] == 42.0)
    assert server.rpm_slider.value == 42
    assert len(server.gate.refused) == refused


def test_the_rpm_rule_is_the_preset_keys_tip_speed_limit():
    """A speed the slider allows but the scene's time step does not (the tip would move more than
    0.05 d a step) is refused with the limit in the message, like the preset key."""
    from mixerlab.lab.controls import ControlError, check_rpm
    from mixerlab.settings.config import Config, max_rpm, smallest_collision_time

    soft = [f"material.{k}.stiffness_n_N_m=5.0" for k in ("particle_particle", "particle_wall")]
    config = Config.from_toml(PRESET_DIR / "smoke.toml", soft + ["impeller.rpm=10"])  # soft: a long t_c
    dt = 0.125 * smallest_collision_time(config)
    limit = max_rpm(config.shell.radius_m, config.particles.diameter_min_m, dt)
    assert limit < 300  # at the coarsest dt the tip limit, not the slider, binds
    assert check_rpm(0.99 * limit, config, 0.125) == pytest.approx(0.99 * limit)
    with pytest.raises(ControlError, match=rf"at most 0.05 is allowed, i.e. \|rpm\| <= {limit:.0f}"):
        check_rpm(1.01 * limit, config, 0.125)


def test_a_preset_asking_a_tip_speed_past_the_limit_is_refused_before_anything_is_written(tmp_path):
    """rpm = 1e308 used to settle the bed, write a run file and run until a guard stopped it."""
    import subprocess

    out = tmp_path / "fast.h5"
    done = subprocess.run([sys.executable, "-m", "mixerlab.cli", "run", "smoke", "--out", str(out),
                           "--set", "impeller.rpm=1e308"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    line, = done.stderr.strip().splitlines()
    assert "'impeller.rpm' = 1e+308: the impeller's tip (r = 0.02 m) would move inf" in line
    assert line.endswith("at most 0.05 is allowed, i.e. |rpm| <= 3548")
    assert list(tmp_path.iterdir()) == []
