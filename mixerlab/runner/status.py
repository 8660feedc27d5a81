"""Whether a run file is finished: its last frame is the last step of its own Schedule (no Taichi)."""
from __future__ import annotations

from pathlib import Path

from mixerlab.io import read_run
from mixerlab.protocol.schedule import reached_end
from mixerlab.settings.config import Config


def run_is_complete(path: Path) -> bool:
    """True when the run file at path exists and holds its protocol's last step."""
    if not path.exists():
        return False
    run = read_run(path)
    return run.n_frames > 0 and reached_end(Config.from_dict(run.parameters), int(run.steps[-1]), float(run.times[-1]))
