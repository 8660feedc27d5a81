"""`mixerlab serve`: the browser lab on one preset, or the replay of one or two run files.

    serve("presets/classroom.toml", host="127.0.0.1", port=8080)   # blocks until Ctrl-C
    lab = serve(..., block=False)   # returns a Lab (lab.url, lab.controller, lab.server); lab.close()
    lab = serve_replay(["blade.h5", "disc.h5"], block=False)   # a ReplayLab (lab.replay, lab.server)

serve starts the simulation thread (mixerlab.lab.controller.Controller) and the viser page
(mixerlab.app.server.LabServer); serve_replay a lab.replay.Replay and its page
(mixerlab.app.replay.ReplayServer). Each prints the URL (the teacher's once, in classroom mode)
and runs until interrupted. Binds 127.0.0.1 unless another host is given.
"""
from __future__ import annotations

import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from mixerlab.lab.classroom import Classroom
from mixerlab.lab.controller import DEFAULT_BED_CACHE, Controller
from mixerlab.lab.replay import Replay
from mixerlab.settings.errors import UsageError
from mixerlab.settings.presets import PRESET_DIR

DEFAULT_PRESET = PRESET_DIR / "classroom.toml"


def shipped_presets(directory: Path = PRESET_DIR) -> dict[str, Path]:
    """name -> path of the presets offered in the page's preset choice."""
    return {p.stem: p for p in sorted(Path(directory).glob("*.toml"))}


def allowed_presets(preset: Path, folder: str | Path | None = None) -> dict[str, Path]:
    """The allow-list of the page's preset choice: the shipped presets, those of the folder the
    teacher named (a name there wins over a shipped one) and the preset being served."""
    presets = shipped_presets()
    if folder is not None:
        if not Path(folder).is_dir():
            raise UsageError(f"--presets '{folder}': not a folder (give the folder of the presets the page may offer)")
        presets.update(shipped_presets(Path(folder)))
    if preset.resolve().parent != PRESET_DIR:
        presets = {preset.stem: preset, **presets}
    return presets


@dataclass
class Lab:
    """A running lab: the controller (simulation thread) and its web server."""

    controller: Controller
    server: object  # mixerlab.app.server.LabServer

    @property
    def url(self) -> str:
        return self.server.url

    def close(self) -> None:
        """Stop the web server, then the simulation (frees the Taichi fields)."""
        self.server.close()
        self.controller.close()


def serve(preset_path: str | Path | None = None, host: str = "127.0.0.1", port: int | None = None, *,
          overrides: Sequence[str] = (), bed_cache: str | Path | None = DEFAULT_BED_CACHE,
          publish_hz: float = 15.0, block: bool = True, wait_ready: float | None = None,
          classroom: Classroom | None = None, presets_dir: str | Path | None = None, out=sys.stdout) -> Lab | None:
    """Serve the lab on preset_path (default the shipped classroom preset) at http://host:port.

    port: None takes 8080 or the next free port after it; a port given must be in 1..65535 and
    free, else ConfigError (before the simulation starts).
    overrides: dotted `key=value` settings; bed_cache: settled-bed cache directory (None: settle
    every time); block: run until Ctrl-C and return None, else return the running Lab;
    wait_ready: seconds to wait for the first running frame before returning (None: don't wait);
    classroom: the teacher token and limits (lab.classroom; None: every client controls, which
    lab.classroom.check_host allows on this machine only); presets_dir: a folder whose presets
    the page offers besides the shipped ones.
    """
    from mixerlab.app.server import LabServer

    path = Path(preset_path) if preset_path is not None else DEFAULT_PRESET
    presets = allowed_presets(path, presets_dir)
    controller = Controller(path, overrides=overrides, presets=presets, bed_cache=bed_cache, publish_hz=publish_hz,
                            start=False)
    try:
        server = LabServer(controller, host=host, port=port, presets=presets, classroom=classroom)
    except BaseException:
        controller.close()
        raise
    controller.start()
    lab = Lab(controller, server)
    _announce(server, host, controller.config.name, out)
    if wait_ready:
        controller.wait_for(lambda s: s.status["phase"] in ("running", "paused", "error"), wait_ready)
    if not block:
        return lab

    def stopped() -> bool:
        if controller.phase == "stopped":
            print(f"MixerLab: the simulation stopped: {controller.loop_error}", file=out)
        return controller.phase == "stopped"

    _run_until_interrupted(lab, stopped, out)
    return None


@dataclass
class ReplayLab:
    """A running replay: the Replay (its clock and files) and its web server."""

    replay: Replay
    server: object  # mixerlab.app.replay.ReplayServer

    @property
    def url(self) -> str:
        return self.server.url

    def close(self) -> None:
        """Stop the web server, then the replay (closes its files)."""
        self.server.close()
        self.replay.close()


def serve_replay(paths: Sequence[str | Path], host: str = "127.0.0.1", port: int | None = None, *,
                 block: bool = True, classroom: Classroom | None = None, out=sys.stdout) -> ReplayLab | None:
    """Replay one run file, or two side by side on one clock, at http://host:port (port, block and
    classroom as for serve). A path that is not a run file with frames is a UsageError naming it."""
    from mixerlab.app.replay import ReplayServer

    try:
        replay = Replay(paths)
    except (ValueError, OSError) as exc:  # not a MixerLab run file, unreadable, no complete frame, no shared time
        raise UsageError(f"--replay: {exc} (give the .h5 files written by mixerlab run)") from None
    try:
        server = ReplayServer(replay, host=host, port=port, classroom=classroom)
    except BaseException:
        replay.close()
        raise
    lab = ReplayLab(replay, server)
    _announce(server, host, " and ".join(str(rec.path) for rec in replay.recordings), out)
    if block:
        _run_until_interrupted(lab, lambda: False, out)
        return None
    return lab


def _announce(server, host: str, what: str, out) -> None:
    """Print the URL; in classroom mode the students' and, once, the teacher's."""
    students, teacher = server.classroom.urls(host, server.server.get_port())
    if teacher is None:
        print(f"MixerLab: {what} at {server.url}", file=out, flush=True)
    else:
        print(f"MixerLab: {what} for a class. Students open {students}\n"
              f"  The teacher's page (it moves the controls; keep this URL to yourself, it is shown only "
              f"now):\n  {teacher}", file=out, flush=True)


def _run_until_interrupted(lab: Lab | ReplayLab, stopped, out) -> None:
    """Serve until Ctrl-C or until stopped() says so, then close the lab."""
    stop = threading.Event()
    try:
        while not stop.wait(0.5):
            if stopped():
                break
    except KeyboardInterrupt:
        print("MixerLab: stopping", file=out)
    finally:
        lab.close()
