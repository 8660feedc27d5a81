"""Lab: the browser lab's controller (one thread owns Taichi; requests in, snapshots out), the replay of
run files (snapshots out, no Taichi) and `mixerlab serve`.

The page (app/) talks to the package through these names only."""
from mixerlab.model.geometry import Blade, Disc, MeshImpeller, Shell
from mixerlab.settings.config import COLOURINGS
from mixerlab.settings.errors import ConfigError
from mixerlab.lab import controls
from mixerlab.lab.classroom import Classroom, RebuildBudget
from mixerlab.lab.controls import ControlError
from mixerlab.lab.controller import Controller
from mixerlab.lab.replay import SPEED_RANGE, Replay, ReplayView, check_seek, check_speed
from mixerlab.lab.snapshot import MixingCurve, Snapshot

__all__ = ["Blade", "COLOURINGS", "Classroom", "RebuildBudget", "ConfigError", "ControlError", "Controller", "Disc", "MeshImpeller", "MixingCurve",
           "Replay", "ReplayView", "SPEED_RANGE", "Shell", "Snapshot", "check_seek", "check_speed", "controls"]
