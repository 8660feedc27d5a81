"""`mixerlab serve`: the browser lab on one preset.

    serve("presets/classroom.toml", host="127.0.0.1", port=8080)   # blocks until Ctrl-C
    lab = serve(..., block=False)   # returns a Lab (lab.url, lab.controller, lab.server); lab.close()

Starts the simulation thread (mixerlab.lab.controller.Controller) and the viser page
(mixerlab.app.server.LabServer), prints the URL, and runs until interrupted. Binds 127.0.0.1
unless another host is given.
"""
from __future__ import annotations

import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from mixerlab.lab.classroom import Classroom
from mixerlab.lab.controller import DEFAULT_BED_CACHE, Controller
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
    students, teacher = server.classroom.urls(host, server.server.get_port())
    if teacher is None:
        print(f"MixerLab: {controller.config.name} at {lab.url}", file=out, flush=True)
    else:
        print(f"MixerLab: {controller.config.name} for a class. Students open {students}\n"
              f"  The teacher's page (it moves the controls; keep this URL to yourself, it is shown only "
              f"now):\n  {teacher}", file=out, flush=True)
    if wait_ready:
        controller.wait_for(lambda s: s.status["phase"] in ("running", "paused", "error"), wait_ready)
    if not block:
        return lab
    stop = threading.Event()
    try:
        while not stop.wait(0.5):
            if controller.phase == "stopped":
                print(f"MixerLab: the simulation stopped: {controller.loop_error}", file=out)
                break
    except KeyboardInterrupt:
        print("MixerLab: stopping", file=out)
    finally:
        lab.close()
    return None
