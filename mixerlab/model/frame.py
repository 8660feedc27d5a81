"""Frame: an immutable snapshot of the simulation as numpy copies.

Analysis, the recorder and the viewer see Frames, never Taichi fields.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Frame:
    """One instant of a run, particles in their original (input) order.

    t: simulated time [s]; step: step index since the start of the run;
    x: positions (N, 3) [m]; v: velocities (N, 3) [m/s]; omega: angular velocities (N, 3) [rad/s];
    radius: (N,) [m]; labels: (N,) int32 colour class (-1 = not coloured yet);
    impeller_angle: impeller angle about +z [rad]; rpm: impeller speed at this instant [rev/min].
    """

    t: float
    step: int
    x: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    radius: np.ndarray
    labels: np.ndarray
    impeller_angle: float
    rpm: float

    @property
    def n(self) -> int:
        """Number of particles."""
        return int(self.x.shape[0])
