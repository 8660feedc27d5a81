"""MixerLab: a discrete element laboratory for granular mixing in stirred, high-shear mixers."""
import os

os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "false")  # no banner on import

from .config import Config, ConfigError
from .frame import Frame
from .scene import Blade, Disc, Material, Scene, Shell
from .simulator import SimulationError, Simulator

__version__ = "0.1.0"

__all__ = ["Blade", "Config", "ConfigError", "Disc", "Frame", "Material", "Scene", "Shell",
           "SimulationError", "Simulator", "__version__"]
