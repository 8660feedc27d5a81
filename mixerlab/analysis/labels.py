"""Colour classes from positions: quadrants, equal-area annuli, height layers.

All functions take positions x (N, 3) [m] and return int32 labels (N,).
"""
from __future__ import annotations

import math

import numpy as np

from mixerlab.settings.config import COLOURINGS

COLOUR_CLASSES = 4  # colour classes of the protocol's colourings


def quadrant_labels(x: np.ndarray, angle0: float = 0.0) -> np.ndarray:
    """Label 0..3 by azimuthal sector about the z axis.

    Sector k spans azimuths [angle0 + k*pi/2, angle0 + (k+1)*pi/2), measured
    anticlockwise seen from above (+z). angle0 in radians.
    """
    x = np.asarray(x, dtype=float)
    phi = np.mod(np.arctan2(x[:, 1], x[:, 0]) - angle0, 2.0 * np.pi)
    return (np.floor(phi / (0.5 * np.pi)).astype(np.int32)) % 4


def annulus_labels(x: np.ndarray, shell_radius: float, n: int = 4) -> np.ndarray:
    """Label 0..n-1 by radius in n equal-area annuli (0 = innermost).

    Annulus k spans R*sqrt(k/n) <= r < R*sqrt((k+1)/n), R = shell_radius [m];
    points with r >= R go to the outermost annulus.
    """
    x = np.asarray(x, dtype=float)
    r2 = (x[:, 0] ** 2 + x[:, 1] ** 2) / shell_radius**2
    return np.clip(np.floor(n * r2), 0, n - 1).astype(np.int32)


def layer_labels(x: np.ndarray, n: int = 4, z_top: float | None = None) -> np.ndarray:
    """Label 0..n-1 by height in n layers of equal thickness from the floor z=0 to z_top.

    z_top [m] defaults to the highest particle; 0 = bottom layer, points outside
    [0, z_top) are put in the nearest end layer.
    """
    z = np.asarray(x, dtype=float)[:, 2]
    top = z.max() if z_top is None else z_top
    return np.clip(np.floor(n * z / top), 0, n - 1).astype(np.int32)


def colour_labels(colouring: str, x: np.ndarray, shell_radius_m: float, bed_depth_m: float,
                  impeller_angle: float) -> np.ndarray:
    """COLOUR_CLASSES colour classes (N,) int32 by position x (N, 3) [m].

    quadrants: azimuthal sectors starting at the impeller angle [rad] (a blade lies on a sector
    boundary); annuli: equal-area rings of the shell; layers: equal-height slices of the bed of
    depth bed_depth_m [m] (particles above it join the top layer).
    """
    if colouring == "quadrants":
        return quadrant_labels(x, math.fmod(impeller_angle, 2.0 * math.pi))
    if colouring == "annuli":
        return annulus_labels(x, shell_radius_m, COLOUR_CLASSES)
    if colouring == "layers":
        return layer_labels(x, COLOUR_CLASSES, z_top=bed_depth_m)
    raise ValueError(f"colouring '{colouring}' is not one of {', '.join(COLOURINGS)}")
