"""Class centroids, angular-velocity profiles (against radius, and against height in the core) and the
rigid-body estimate of Knight et al. (2001)."""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def centroids(x: np.ndarray, labels: np.ndarray, n_classes: int) -> np.ndarray:
    """(n_classes, 3) mean position [m] of each class 0..n_classes-1; NaN for an empty class."""
    x = np.asarray(x, dtype=float)
    labels = np.asarray(labels)
    out = np.full((n_classes, 3), np.nan)
    for c in range(n_classes):
        members = labels == c
        if members.any():
            out[c] = x[members].mean(axis=0)
    return out


def centroid_radius_in_diameters(x: np.ndarray, labels: np.ndarray, n_classes: int, diameter: float) -> np.ndarray:
    """(n_classes,) distance of each class centroid from the mixer axis, in particle diameters."""
    c = centroids(x, labels, n_classes)
    return np.hypot(c[:, 0], c[:, 1]) / diameter


def turning_rate(t: np.ndarray, azimuth: np.ndarray) -> float:
    """The mean turning rate [rad/s] of k unwrapped azimuths [rad] sampled at t [s], (frames, k): each
    one's least-squares slope, averaged over those without a gap (NaN if none has one)."""
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return math.nan
    columns = np.asarray(azimuth, dtype=float).reshape(t.size, -1).T
    slopes = [np.polyfit(t, a, 1)[0] for a in columns if np.isfinite(a).all()]
    return float(np.mean(slopes)) if slopes else math.nan


def _pooled(a: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
    """All rows of one (N, 3) array, a stacked (F, N, 3) array or a sequence of (N_f, 3) arrays."""
    if isinstance(a, np.ndarray):
        return a.reshape(-1, 3).astype(float)
    return np.concatenate([np.asarray(f, dtype=float).reshape(-1, 3) for f in a])


def angular_velocity_profile(
    x: np.ndarray | Sequence[np.ndarray],
    v: np.ndarray | Sequence[np.ndarray],
    shell_radius: float,
    n_bins: int = 20,
    r_min: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean angular velocity about z as a function of radius, pooled over frames.

    x, v: positions [m] and velocities [m/s] of one frame (N, 3), stacked frames
    (F, N, 3), or sequences of per-frame (N_f, 3) arrays. Each particle sample gives
    omega_z = (x vy - y vx) / r^2 [rad/s]; samples are binned in n_bins equal-width
    bins of r over [0, shell_radius] and averaged (all frames and particles alike).
    Samples with r < r_min * shell_radius (omega undefined on the axis) or r > R are dropped.
    Returns (bin centres in r/R, mean omega_z [rad/s] (NaN for empty bins), sample counts).
    """
    x, v = _pooled(x), _pooled(v)
    r2 = x[:, 0] ** 2 + x[:, 1] ** 2
    keep = r2 >= (r_min * shell_radius) ** 2
    x, v, r2 = x[keep], v[keep], r2[keep]
    omega = (x[:, 0] * v[:, 1] - x[:, 1] * v[:, 0]) / r2
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    r = np.sqrt(r2) / shell_radius
    counts, _ = np.histogram(r, bins=edges)
    sums, _ = np.histogram(r, bins=edges, weights=omega)
    with np.errstate(invalid="ignore"):
        mean = sums / counts
    return 0.5 * (edges[1:] + edges[:-1]), mean, counts


def core_layer_profile(
    x: np.ndarray | Sequence[np.ndarray],
    v: np.ndarray | Sequence[np.ndarray],
    w: np.ndarray | Sequence[np.ndarray],
    shell_radius: float,
    diameter: float,
    n_layers: int = 8,
    core_fraction: float = 0.5,
    r_min: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How the core (r < core_fraction R) turns, layer by layer of particles above the floor.

    x, v, w: positions [m], velocities [m/s] and particle angular velocities [rad/s], shaped as for
    angular_velocity_profile. Layer k holds the centres with k d <= z < (k + 1) d (d the mean
    diameter [m]); its samples give the mean omega_z = (x vy - y vx) / r^2 about the mixer axis
    [rad/s] and the mean spin about the radial direction, w . r_hat [rad/s]. A sphere rolling between
    a floor moving at u and a layer above it at u' (both along phi) spins about r_hat at (u - u') / d,
    so the first layer's spin says how far it works as a ball bearing under the bed.
    Returns (omega_z per layer, spin per layer, sample counts); NaN for an empty layer.
    """
    x, v, w = _pooled(x), _pooled(v), _pooled(w)
    r = np.hypot(x[:, 0], x[:, 1])
    layer = np.floor(x[:, 2] / diameter).astype(int)
    keep = (r >= r_min * shell_radius) & (r < core_fraction * shell_radius) & (layer >= 0) & (layer < n_layers)
    x, v, w, r, layer = x[keep], v[keep], w[keep], r[keep], layer[keep]
    omega = (x[:, 0] * v[:, 1] - x[:, 1] * v[:, 0]) / r**2
    spin = (x[:, 0] * w[:, 0] + x[:, 1] * w[:, 1]) / r
    counts = np.bincount(layer, minlength=n_layers)
    with np.errstate(invalid="ignore"):
        return (np.bincount(layer, omega, n_layers) / counts, np.bincount(layer, spin, n_layers) / counts, counts)


def knight_omega(shell_radius: float, g: float = 9.81) -> float:
    """Rigid-body bed angular velocity omega_D = sqrt(7 g / (9 R)) [rad/s] (Knight et al. 2001).

    shell_radius R [m], g [m/s^2]; eq. (3) of Sinnott & Cleary (2003).
    """
    return float(np.sqrt(7.0 * g / (9.0 * shell_radius)))

