"""MixerLab: a discrete element laboratory for granular mixing in stirred, high-shear mixers.

The names below are imported on first use, so `import mixerlab.analysis` (or `mixerlab analyze`)
never starts Taichi; only the engine does.
"""
import importlib
import os

os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "false")  # no banner on import

__version__ = "0.1.0"

_HOME = {"Config": "mixerlab.settings.config", "ConfigError": "mixerlab.settings.config",
         "Frame": "mixerlab.model.frame", "Blade": "mixerlab.model.scene", "Disc": "mixerlab.model.scene",
         "Material": "mixerlab.model.scene", "Scene": "mixerlab.model.scene", "Shell": "mixerlab.model.scene",
         "SimulationError": "mixerlab.engine.simulator", "Simulator": "mixerlab.engine.simulator"}

__all__ = [*sorted(_HOME), "__version__"]


def __getattr__(name: str):
    if name in _HOME:
        return getattr(importlib.import_module(_HOME[name]), name)
    raise AttributeError(f"module 'mixerlab' has no attribute {name!r}")
