"""Classroom mode, through viser's wire protocol: only the page that shows the teacher token moves the
controls, students' attempts change nothing, the room's limits hold, and `mixerlab serve` refuses to
bind beyond this machine without a token."""
from __future__ import annotations

import io
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest

from mixerlab.app.server import LabServer
from mixerlab.lab.classroom import Classroom, read_token
from mixerlab.lab.controller import Controller
from mixerlab.lab.scenes import SceneKeeper
from mixerlab.lab.serve import PRESET_DIR, serve, shipped_presets
from tests.test_lab_security import HostileClient, free_port, wait_until

TOKEN = "teacher-token-for-tests-0123456789"


@pytest.fixture()
def room():
    """A lab in classroom mode on a controller that is not started (requests stay pending: no Taichi)."""
    ctrl = Controller(PRESET_DIR / "smoke.toml", presets=shipped_presets(), bed_cache=None, start=False)
    server = LabServer(ctrl, port=free_port(), classroom=Classroom(TOKEN, max_clients=3, rebuilds_per_minute=1))
    clients = []

    def join(path: str = "") -> HostileClient:
        before = len(server.server.get_clients())
        client = HostileClient(server.url + path)
        clients.append(client)
        wait_until(lambda: len(server.server.get_clients()) > before)
        return client

    yield server, ctrl, join
    for client in clients:
        client.close()
    server.close()
    ctrl.close()


def uuid(handle) -> str:
    return handle._impl.uuid


def test_only_the_teacher_moves_the_controls(room):
    server, ctrl, join = room
    teacher, student, guesser = join(f"/teacher/{TOKEN}"), join(), join("/teacher/wrong-token-0123456789abc")
    teacher.update(uuid(server.rpm_slider), value=50)
    wait_until(lambda: ctrl.pending().get("rpm") == 50.0)
    for who in (student, guesser):
        before = len(server.gate.refused)
        who.update(uuid(server.rpm_slider), value=250)
        who.update(uuid(server.pause_btn), value=True)
        wait_until(lambda: len(server.gate.refused) == before + 2)
        assert all("read-only" in why for _, why in server.gate.refused[-2:])
    time.sleep(0.2)
    assert ctrl.pending() == {"rpm": 50.0}
    assert server.rpm_slider.value == 50
    before = len(server.gate.refused)
    student.update(uuid(server.top_btn), value=True)  # a view button moves only that student's camera
    time.sleep(0.3)
    assert len(server.gate.refused) == before


def test_the_room_has_a_client_limit_a_rebuild_budget_and_a_message_rate(room):
    server, ctrl, join = room
    teacher = join(f"/teacher/{TOKEN}")
    join(), join()
    late = HostileClient(server.url)  # the fourth page: closed
    assert late.closed.wait(20)
    assert late.ws.protocol.close_rcvd.code == 1008 and "full" in late.ws.protocol.close_rcvd.reason
    late.close()

    teacher.update(uuid(server.rebuild_btn), value=True)
    wait_until(lambda: "rebuild" in ctrl.pending())
    before = len(server.gate.refused)
    teacher.update(uuid(server.rebuild_btn), value=True)
    wait_until(lambda: len(server.gate.refused) > before)
    assert server.gate.refused[-1][1].startswith("Rebuild: at most 1 a minute; wait")

    time.sleep(1.1)  # a full bucket
    before, start = len(server.gate.refused), time.monotonic()
    for k in range(60):
        teacher.update(uuid(server.rpm_slider), value=1 + k % 100)
    wait_until(lambda: any("changes a second" in why for _, why in server.gate.refused[before:]))
    settled = -1
    while settled != len(server.gate.refused):  # until every one of the 60 has been judged
        settled = len(server.gate.refused)
        time.sleep(0.5)
    took = time.monotonic() - start - 0.5
    passed = 60 - sum("changes a second" in why for _, why in server.gate.refused[before:])
    assert 20 <= passed <= 20 + 20 * took + 1, (passed, took)  # the burst, and what refilled while they came


def test_the_teacher_url_is_printed_once_and_the_page_never_holds_the_token():
    out = io.StringIO()
    lab = serve(PRESET_DIR / "smoke.toml", bed_cache=None, block=False, out=out,
                classroom=Classroom(TOKEN), host="127.0.0.1")
    try:
        lines = out.getvalue().splitlines()
        assert sum(TOKEN in line for line in lines) == 1
        teacher = next(line.strip() for line in lines if TOKEN in line)
        port = lab.server.server.get_port()
        assert teacher == f"http://127.0.0.1:{port}/?websocket=ws://127.0.0.1:{port}/teacher/{TOKEN}"
        assert f"Students open http://127.0.0.1:{port}/" in out.getvalue()
        texts = [str(getattr(h._impl, name, "")) for h in lab.server.server.gui._gui_input_handle_from_uuid.values()
                 for name in ("value", "label", "hint", "content")]
        assert texts and not any(TOKEN in t for t in texts)
    finally:
        lab.close()


def test_serving_beyond_this_machine_needs_a_token(tmp_path):
    done = subprocess.run([sys.executable, "-m", "mixerlab.cli", "serve", "smoke", "--host", "0.0.0.0"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip() == ("mixerlab serve: --host 0.0.0.0: serving beyond this machine needs "
                                   "--teacher-token auto (or FILE), so that only the teacher's page moves the "
                                   "controls; or serve on --host 127.0.0.1")
    (tmp_path / "short").write_text("abc\n")
    with pytest.raises(Exception, match="at least 16 characters"):
        read_token(str(tmp_path / "short"))
    (tmp_path / "good").write_text(TOKEN + "\n")
    assert read_token(str(tmp_path / "good")) == TOKEN
    assert len(read_token("auto")) >= 32 and read_token("auto") != read_token("auto")


def test_kept_simulators_stay_within_the_memory_budget_least_recently_used_first():
    closed = []

    class Sim:
        def __init__(self, name, n):
            self.name, self.scene = name, SimpleNamespace(n=n)

        def close(self):
            closed.append(self.name)

    from mixerlab.model.budget import memory_bytes
    from mixerlab.settings.config import Config

    config = Config.from_toml(PRESET_DIR / "smoke.toml")
    one = memory_bytes(config, 1000)["fields"]
    sims = {"blade": Sim("blade", 1000), "mesh:a": Sim("mesh:a", 1000), "disc": Sim("disc", 1000)}
    keeper = SimpleNamespace(_sims=sims, sim=sims["disc"], config=config, memory_budget_bytes=2.5 * one)
    SceneKeeper._fit_memory(keeper)
    assert closed == ["blade"] and list(sims) == ["mesh:a", "disc"]
    keeper.memory_budget_bytes = 0.5 * one  # the current simulator always stays
    SceneKeeper._fit_memory(keeper)
    assert closed == ["blade", "mesh:a"] and list(sims) == ["disc"]
