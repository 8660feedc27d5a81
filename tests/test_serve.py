"""`mixerlab serve` ports: an invalid or busy port that was given is refused with one line (exit 2)
before the simulation starts; with no port, 8080 or the next free one is taken."""
from __future__ import annotations

import socket
import subprocess
import sys

import pytest

from mixerlab.app.server import DEFAULT_PORT, LabServer
from mixerlab.lab.controller import Controller
from mixerlab.lab.serve import PRESET_DIR


def serve_cli(*args: str) -> subprocess.CompletedProcess:
    """`mixerlab serve smoke ARGS` in a subprocess (a hang fails the test instead of blocking it)."""
    return subprocess.run([sys.executable, "-m", "mixerlab.cli", "serve", "smoke", *args],
                          capture_output=True, text=True, timeout=120)


def one_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    return lines[0]


@pytest.mark.parametrize("port", ["99999", "0", "-1"])
def test_serve_refuses_an_invalid_port(port):
    done = serve_cli("--port", port)
    assert done.returncode == 2
    assert one_line(done.stderr) == f"mixerlab serve: port {port}: must be a whole number in 1..65535"


def test_serve_refuses_a_busy_port_it_was_given():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        done = serve_cli("--port", str(port))
    assert done.returncode == 2
    line = one_line(done.stderr)
    assert line.startswith(f"mixerlab serve: port {port} on 127.0.0.1 is in use"), line


def test_serve_without_a_port_takes_the_next_free_one():
    with socket.socket() as held:
        try:
            held.bind(("127.0.0.1", DEFAULT_PORT))
            held.listen()
        except OSError:
            pass  # another program has it: busy all the same
        ctrl = Controller(PRESET_DIR / "smoke.toml", bed_cache=None, start=False)
        lab = LabServer(ctrl)
        try:
            assert lab.server.get_port() > DEFAULT_PORT
            assert lab.url == f"http://127.0.0.1:{lab.server.get_port()}"
        finally:
            lab.close()
            ctrl.close()
