"""Geometry of the mixer, in one place: the shell, the blade's plates (boxes in the impeller frame)
and the disc, and the impeller a Config asks for. The kernels' wall constants, the fill's keep-out,
the lab's blade-intrusion check and the viewer's meshes are all built from these (numpy only).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mixerlab.settings.config import Config


@dataclass(frozen=True)
class Shell:
    """Cylindrical shell about the z axis: radius and height [m]; `lid` closes it at z = height."""

    radius: float
    height: float
    lid: bool = False


@dataclass(frozen=True)
class Blade:
    """Blade impeller: `arms` rectangular plates through the axis, evenly spaced.

    An even number of arms is arms/2 plates spanning the diameter; an odd number is that many
    half-plates from the axis. tip_radius, height, thickness, floor_clearance in m.
    """

    arms: int = 2
    tip_radius: float = 0.068
    height: float = 0.020
    thickness: float = 0.005
    floor_clearance: float = 0.0

    @property
    def plates(self) -> int:
        return self.arms // 2 if self.arms % 2 == 0 else self.arms

    @property
    def full_plates(self) -> bool:
        """True when each plate spans the whole diameter."""
        return self.arms % 2 == 0

    @property
    def plate_angles(self) -> tuple[float, ...]:
        """Angle [rad] of each plate's axis from the impeller's: pi/plates apart for full plates,
        2 pi/plates for half plates."""
        return tuple(k * (1.0 if self.full_plates else 2.0) * math.pi / self.plates for k in range(self.plates))

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """A plate as a box in its own frame (along its axis, across it, height) [m]: lo (3,), hi (3,).
        Along the axis from -tip (full plates) or 0 (half plates) to tip; +-thickness/2 across."""
        lo = np.array([-self.tip_radius if self.full_plates else 0.0, -0.5 * self.thickness, self.floor_clearance])
        hi = np.array([self.tip_radius, 0.5 * self.thickness, self.floor_clearance + self.height])
        return lo, hi

    def distance(self, x: np.ndarray, angle: float = 0.0) -> np.ndarray:
        """Distance [m] (N,) from points x (N, 3) [m] to the nearest plate of the blade turned to
        `angle` [rad] (0 inside a plate): the closest point on each box, as kernels/walls.py."""
        x = np.asarray(x, float)
        lo, hi = self.box
        dist = np.full(len(x), np.inf)
        for phi in self.plate_angles:
            c, s = math.cos(angle + phi), math.sin(angle + phi)
            q = np.stack([x[:, 0] * c + x[:, 1] * s, -x[:, 0] * s + x[:, 1] * c, x[:, 2]], axis=1)
            dist = np.minimum(dist, np.linalg.norm(q - np.clip(q, lo, hi), axis=1))
        return dist

    def footprint(self, xy: np.ndarray, margin: float) -> np.ndarray:
        """Mask (N,) of plan-view points xy (N, 2) [m] within `margin` [m] (per axis) of a plate at
        impeller angle 0: the columns the fill keeps clear up to the blade's top."""
        lo, hi = self.box
        near = np.zeros(len(xy), dtype=bool)
        for phi in self.plate_angles:
            along = xy[:, 0] * math.cos(phi) + xy[:, 1] * math.sin(phi)
            across = -xy[:, 0] * math.sin(phi) + xy[:, 1] * math.cos(phi)
            near |= (np.abs(across) < hi[1] + margin) & (along > lo[0] - margin) & (along < hi[0] + margin)
        return near


@dataclass(frozen=True)
class Disc:
    """Disc impeller: the floor region r < radius [m] turns with the impeller."""

    radius: float


def impeller_for(config: Config, kind: str | None = None) -> Blade | Disc | None:
    """The impeller of config's [impeller] table, as `kind` ("blade", "disc" or "none"; default
    impeller.type), with its sizes from the shell's radius."""
    imp, R = config.impeller, config.shell.radius_m
    kind = imp.type if kind is None else kind
    if kind == "blade":
        return Blade(imp.blade_arms, imp.blade_tip_radius(R), imp.blade_height_m, imp.blade_thickness_m,
                     imp.blade_floor_clearance_m)
    if kind == "disc":
        return Disc(imp.disc_radius(R))
    return None
