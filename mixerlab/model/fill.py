"""Fill: non-overlapping random insertion of near mono-size spheres into the shell.

Particles go on a loose square lattice (pitch particles.fill_spacing, 1.1 d_max by default) inside the shell, each jittered at
random by up to 0.05 d_max per axis, so no two overlap, and none touches the floor, the shell or
the blade at angle 0. The count comes from the target bed depth at an assumed settled solids
fraction of 0.60 (random packing of frictional spheres); the settle stage measures the real one.
"""
from __future__ import annotations

import math

import numpy as np

from mixerlab.model.budget import check_memory
from mixerlab.model.geometry import Blade, MeshImpeller
from mixerlab.settings.config import Config, ConfigError

SETTLED_SOLIDS_FRACTION = 0.60
JITTER = 0.05  # in units of d_max, per axis: spacing - 2 * jitter >= d_max, so no overlap


def particle_count(config: Config) -> int:
    """Particles needed for the target bed depth: phi * pi R^2 depth / mean sphere volume."""
    p = config.particles
    if p.count > 0:
        return p.count
    d0, d1 = p.diameter_min_m, p.diameter_max_m
    mean_d3 = (d1**4 - d0**4) / (4 * (d1 - d0)) if d1 > d0 else d0**3  # <d^3> for d uniform
    bed_volume = math.pi * config.shell.radius_m**2 * p.bed_depth_m
    return max(1, round(SETTLED_SOLIDS_FRACTION * bed_volume / (math.pi / 6 * mean_d3)))


def lattice_sites(config: Config, impeller) -> np.ndarray:
    """Candidate centres [m] (M, 3), bottom layer first, clear of floor, shell and `impeller` (the
    scene's, model.geometry.impeller_for) at angle 0."""
    p, s = config.particles, config.shell
    d = p.diameter_max_m
    a = p.fill_spacing * d
    r_fit = s.radius_m - 0.5 * a
    n_side = int(r_fit // a)
    g = np.arange(-n_side, n_side + 1) * a
    gx, gy = np.meshgrid(g, g, indexing="xy")
    layer = np.stack([gx.ravel(), gy.ravel()], axis=1)
    layer = layer[np.hypot(layer[:, 0], layer[:, 1]) <= r_fit]
    blade = impeller if isinstance(impeller, Blade) else None
    if blade is not None:
        layer = layer[~blade.footprint(layer, 0.5 * a)]
    n_layers = int((s.height_m - 0.5 * a) // a)
    z = 0.5 * a + np.arange(n_layers) * a
    sites = np.concatenate([np.column_stack([layer, np.full(len(layer), zk)]) for zk in z])
    if blade is not None:
        top = blade.floor_clearance + blade.height
        blocked = blade.footprint(sites[:, :2], 0.5 * a) & (sites[:, 2] < top + 0.5 * a)
        sites = sites[~blocked]
    if isinstance(impeller, MeshImpeller):  # clear of the mesh in 3-D (a mesh may leave room below it)
        sites = sites[impeller.distance(sites) >= 0.5 * a]
    return sites


def fill_shell(config: Config, rng: np.random.Generator, impeller) -> tuple[np.ndarray, np.ndarray]:
    """Positions [m] (N, 3) and radii [m] (N,) of a loose, non-overlapping fill clear of `impeller`; refused (ConfigError)
    before anything is allocated when the machine lacks the memory (mixerlab.model.budget)."""
    p = config.particles
    n = particle_count(config)
    check_memory(config, n)
    sites = lattice_sites(config, impeller)
    if n > len(sites):
        key, value = ("particles.count", p.count) if p.count > 0 else ("particles.bed_depth_m", p.bed_depth_m)
        raise ConfigError(
            f"'{key}' = {value:g}: needs {n} particles but the shell holds only {len(sites)} at fill spacing; "
            f"use a taller or wider shell, or fewer particles")
    d = p.diameter_max_m
    x = sites[:n] + rng.uniform(-JITTER * d, JITTER * d, size=(n, 3))
    radius = 0.5 * rng.uniform(p.diameter_min_m, p.diameter_max_m, size=n)
    return x, radius
