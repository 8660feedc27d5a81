"""Fill: non-overlapping insertion of near mono-size spheres into the shell, in one of two ways
(particles.fill):

- "lattice": a loose square lattice (pitch particles.fill_spacing, 1.1 d_max by default), each site
  jittered at random by up to 0.05 d_max per axis. Settling drops its columns straight down, so the
  floor layer keeps the lattice's square order (it covers pi/4 / 1.1^2 = 0.65 of the floor).
- "random": random sequential insertion into a column of the shell, at centre distances of at
  least 1.05 d_max, tall enough for a number density of 0.25 spheres of that diameter per their
  volume (random sequential addition jams at 0.38), or up to the shell's top; settling pours it
  into a disordered bed.

No two particles overlap, and none touches the floor, the shell or the impeller at angle 0. The count
comes from the target bed depth at an assumed settled solids fraction of 0.60 (random packing of
frictional spheres); the settle stage measures the real one.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from mixerlab.model.budget import check_memory
from mixerlab.model.geometry import Blade, MeshImpeller
from mixerlab.settings.config import Config, ConfigError

SETTLED_SOLIDS_FRACTION = 0.60
JITTER = 0.05  # in units of d_max, per axis: spacing - 2 * jitter >= d_max, so no overlap
RANDOM_DISTANCE = 1.05  # the random fill's least centre distance, in units of d_max
RANDOM_PACKING = 0.25   # number density x volume of a sphere of diameter RANDOM_DISTANCE d_max in the random fill's column
RANDOM_STALL = 20       # batches in a row that place nothing before the random fill gives up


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
    if isinstance(impeller, Blade):
        layer = layer[~impeller.footprint(layer, 0.5 * a)]
    n_layers = int((s.height_m - 0.5 * a) // a)
    z = 0.5 * a + np.arange(n_layers) * a
    sites = np.concatenate([np.column_stack([layer, np.full(len(layer), zk)]) for zk in z])
    return sites[clear_of_impeller(sites, impeller, 0.5 * a)]


def clear_of_impeller(x: np.ndarray, impeller, margin: float) -> np.ndarray:
    """Which points x [m] (M, 3) lie at least margin [m] from `impeller` at angle 0 (a disc is the floor's)."""
    if isinstance(impeller, Blade):
        top = impeller.floor_clearance + impeller.height
        return ~(impeller.footprint(x[:, :2], margin) & (x[:, 2] < top + margin))
    if isinstance(impeller, MeshImpeller):  # in 3-D: a mesh may leave room below it
        return impeller.distance(x) >= margin
    return np.ones(len(x), dtype=bool)


def random_sites(config: Config, impeller, n: int, rng: np.random.Generator) -> np.ndarray:
    """n centres [m] (n, 3), bottom first, at least RANDOM_DISTANCE d_max apart and 0.55 d_max clear of
    floor, shell, top and `impeller`: random sequential insertion, in batches, into the column from the
    floor up to the height where n such spheres pack to RANDOM_PACKING (at most the shell's top).
    Raises ConfigError when the column cannot take n of them."""
    p, s = config.particles, config.shell
    gap, wall = RANDOM_DISTANCE * p.diameter_max_m, 0.55 * p.diameter_max_m
    r_fit = s.radius_m - wall
    height = n * math.pi / 6 * gap**3 / (RANDOM_PACKING * math.pi * r_fit**2)
    z_top = min(s.height_m - wall, wall + height)
    sites, stalled = np.empty((0, 3)), 0
    while len(sites) < n and stalled < RANDOM_STALL:
        m = max(4096, 2 * (n - len(sites)))
        radius, angle = r_fit * np.sqrt(rng.uniform(size=m)), rng.uniform(0.0, 2 * math.pi, size=m)
        c = np.column_stack([radius * np.cos(angle), radius * np.sin(angle), rng.uniform(wall, z_top, size=m)])
        c = c[clear_of_impeller(c, impeller, wall)]
        if len(sites):
            c = c[np.isinf(cKDTree(sites).query(c, distance_upper_bound=gap)[0])]
        keep = np.ones(len(c), dtype=bool)
        keep[cKDTree(c).query_pairs(gap, output_type="ndarray")[:, 1]] = False  # the later of each close pair
        c = c[keep][: n - len(sites)]
        stalled = stalled + 1 if len(c) == 0 else 0
        sites = np.concatenate([sites, c])
    if len(sites) < n:
        raise ConfigError(
            f"'particles.fill' = 'random': needs {n} particles but the shell took only {len(sites)} at random; "
            f"use fill = 'lattice', a taller or wider shell, or fewer particles")
    return sites[np.argsort(sites[:, 2], kind="stable")]


def fill_shell(config: Config, rng: np.random.Generator, impeller) -> tuple[np.ndarray, np.ndarray]:
    """Positions [m] (N, 3) and radii [m] (N,) of a loose, non-overlapping fill clear of `impeller`; refused (ConfigError)
    before anything is allocated when the machine lacks the memory (mixerlab.model.budget)."""
    p = config.particles
    n = particle_count(config)
    check_memory(config, n)
    x = random_sites(config, impeller, n, rng) if p.fill == "random" else _jittered_lattice(config, impeller, n, rng)
    return x, 0.5 * rng.uniform(p.diameter_min_m, p.diameter_max_m, size=n)


def _jittered_lattice(config: Config, impeller, n: int, rng: np.random.Generator) -> np.ndarray:
    """The first n lattice sites [m] (n, 3), each jittered by up to JITTER d_max per axis."""
    p = config.particles
    sites = lattice_sites(config, impeller)
    if n > len(sites):
        key, value = ("particles.count", p.count) if p.count > 0 else ("particles.bed_depth_m", p.bed_depth_m)
        raise ConfigError(
            f"'{key}' = {value:g}: needs {n} particles but the shell holds only {len(sites)} at fill spacing; "
            f"use a taller or wider shell, or fewer particles")
    d = p.diameter_max_m
    return sites[:n] + rng.uniform(-JITTER * d, JITTER * d, size=(n, 3))
