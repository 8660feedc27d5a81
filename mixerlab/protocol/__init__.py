"""Protocol: the paper's stages (fill, settle, ramp, spin-up, recolour, run): `Schedule` says where they
are (schedule.py), `Protocol` drives a simulator through them (driver.py). Imports no Taichi."""
from mixerlab.analysis.labels import COLOUR_CLASSES
from mixerlab.protocol.driver import Protocol
from mixerlab.protocol.schedule import (FILL, OBSERVABLES, RECOLOUR, RUN, SETTLE, SPINUP, STAGES, Schedule,
                                        duration_s, reached_end, spinup_duration_s)

__all__ = ["COLOUR_CLASSES", "FILL", "OBSERVABLES", "Protocol", "RECOLOUR", "RUN", "SETTLE", "SPINUP", "STAGES",
           "Schedule", "duration_s", "reached_end", "spinup_duration_s"]
