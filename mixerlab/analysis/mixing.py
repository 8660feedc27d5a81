"""Grid-based mixing indices (coefficient of variation, % mixed, Lacey) and mixing rates.

Method of Cleary (1998) as used by Sinnott & Cleary (2003): a 3-D grid of cubic cells
is laid over the bed, the local concentration of each colour class is computed per
cell, and its coefficient of variation (CoV) is placed between the fully segregated
and the fully random limits.

Estimator (per class c, over the K used cells with particle counts n_k, N = sum n_k):
    f_k   = (number of class-c particles in cell k) / n_k
    p     = sum_k n_k f_k / N                 (fraction of c among the used particles)
    S^2   = sum_k n_k (f_k - p)^2 / N          (count-weighted variance about p)
    CoV   = S / p
Count weighting makes the mean of f_k exactly p, so pure cells give exactly
S^2 = p(1-p), i.e. the segregated limit CoV_s = sqrt((1-p)/p), whatever the occupancy.

The regions may also be the paper's own (regions="centred"): "local averages ... calculated using
all particles in the region centred at each grid point". Then the grid points are spaced half a
cell apart and each region is the sphere of a cell's volume about its point, so regions overlap
and a particle counts in about eight of them; the same estimator runs over those regions.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

REGIONS = ("cells", "centred")


@dataclass(frozen=True)
class MixingState:
    """Mixing indices of one frame; per-class arrays have shape (n_classes,).

    fraction: p, fraction of each class among the particles in the used cells;
    cov: coefficient of variation S/p (std divided by mean; the paper's text says
    "mean divided by standard deviation", which is inverted);
    cov_s, cov_r: segregated and random limits; percent_mixed: 100 (CoV_s - CoV)/(CoV_s - CoV_r);
    lacey: Lacey index (S0^2 - S^2)/(S0^2 - SR^2); *_mean: averages over classes;
    n_cells_used: number of cells holding at least min_count particles.
    """

    fraction: np.ndarray
    cov: np.ndarray
    cov_s: np.ndarray
    cov_r: np.ndarray
    percent_mixed: np.ndarray
    percent_mixed_mean: float
    lacey: np.ndarray
    lacey_mean: float
    n_cells_used: int


def segregated_cov(p: np.ndarray) -> np.ndarray:
    """CoV of the fully segregated state (every cell pure): sqrt((1-p)/p)."""
    p = np.asarray(p, dtype=float)
    return np.sqrt((1.0 - p) / p)


def random_cov_estimate(p: np.ndarray, cell_counts: np.ndarray, n_particles: int | None = None) -> np.ndarray:
    """Expected CoV of randomly reshuffled labels: sqrt((1-p)/p * (K N - M)/((N-1) M)), with K
    regions holding M = sum n_k particle places among N particles (M = N for disjoint cells, where
    it is sqrt((1-p)/p * (K-1)/(N-1))).

    Reshuffling draws each region's n_k labels without replacement from N, so
    Var(f_k) = p(1-p)/n_k * (N-n_k)/(N-1) and E[S^2] = sum_k n_k Var(f_k)/M exactly, for any
    occupancy or overlap. For large N and cells this is the binomial estimate p(1-p)/n_mean with
    n_mean = N/K. The value returned is sqrt(E[S^2])/p; the mean of the shuffled CoV lies below it
    by a relative ~1/(4(K-1)) (Jensen), negligible next to its scatter ~1/sqrt(2(K-1)).
    """
    counts = np.asarray(cell_counts)
    k, m = counts.size, counts.sum()
    n = m if n_particles is None else n_particles
    p = np.asarray(p, dtype=float)
    return np.sqrt((1.0 - p) / p * (k * n - m) / ((n - 1) * m))


def _cell_index(x: np.ndarray, cell_size: float) -> np.ndarray:
    """Flat index of the cubic cell of each particle; the grid starts at the bounding-box minimum."""
    ijk = np.floor((x - x.min(axis=0)) / cell_size).astype(np.int64)
    return np.ravel_multi_index(ijk.T, ijk.max(axis=0) + 1)


def _regions(x: np.ndarray, cell_size: float, regions: str) -> sparse.csr_matrix:
    """(regions, N) incidence of particles in the regions: cubic cells of side cell_size, or the
    spheres of a cell's volume centred at grid points half a cell apart."""
    n = len(x)
    if regions == "cells":
        _, cell = np.unique(_cell_index(x, cell_size), return_inverse=True)
        return sparse.csr_matrix((np.ones(n), (cell.ravel(), np.arange(n))), shape=(int(cell.max()) + 1, n))
    if regions != "centred":
        raise ValueError(f"regions = {regions!r}: allowed {', '.join(REGIONS)}")
    lo, hi = x.min(axis=0), x.max(axis=0)
    axes = [np.arange(a, b + 0.25 * cell_size, 0.5 * cell_size) for a, b in zip(lo, hi)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    members = cKDTree(x).query_ball_point(points, cell_size * (3.0 / (4.0 * np.pi)) ** (1.0 / 3.0))
    rows = np.repeat(np.arange(len(points)), [len(m) for m in members])
    cols = np.concatenate([np.asarray(m, np.int64) for m in members])
    return sparse.csr_matrix((np.ones(len(cols)), (rows, cols)), shape=(len(points), n))


def _fraction_and_variance(incidence: sparse.csr_matrix, labels: np.ndarray, n_classes: int):
    """Class fractions p and count-weighted variance S^2 of the region fractions about p, per class."""
    onehot = sparse.csr_matrix((np.ones(len(labels)), (np.arange(len(labels)), labels)),
                               shape=(len(labels), n_classes))
    counts = (incidence @ onehot).toarray()  # particles of each class per region
    n_k = counts.sum(axis=1, keepdims=True)
    p = counts.sum(axis=0) / n_k.sum()
    s2 = (n_k * (counts / n_k - p) ** 2).sum(axis=0) / n_k.sum()
    return p, s2


def mixing_state(
    x: np.ndarray,
    labels: np.ndarray,
    cell_size: float,
    n_classes: int | None = None,
    min_count: int = 10,
    n_shuffles: int = 5,
    seed: int | np.random.Generator | None = None,
    regions: str = "cells",
) -> MixingState:
    """Mixing indices of one frame on a grid of cubic cells of side cell_size [m] (or, with
    regions="centred", the overlapping spheres of the module docstring).

    x: positions (N, 3) [m]; labels: (N,) classes 0..n_classes-1 (negative labels,
    i.e. uncoloured particles, are ignored); n_classes defaults to labels.max()+1.
    A sensible cell_size is ~3.5 particle diameters. Cells with fewer than
    min_count particles are excluded; everything (p, limits) uses the remaining particles.
    CoV_r is the mean CoV over n_shuffles random permutations of the labels over the
    current positions (rng = np.random.default_rng(seed)); n_shuffles=0 uses
    random_cov_estimate instead. Lacey: S0^2 = p(1-p), SR^2 = p(1-p)/n_mean.
    """
    x = np.asarray(x, dtype=float)
    labels = np.asarray(labels)
    coloured = labels >= 0
    x, labels = x[coloured], labels[coloured].astype(np.int64)
    n_classes = int(labels.max()) + 1 if n_classes is None else n_classes

    incidence = _regions(x, cell_size, regions)
    n_per_cell = np.asarray(incidence.sum(axis=1)).ravel()
    incidence = incidence[n_per_cell >= min_count]  # the used regions
    inside = np.asarray(incidence.sum(axis=0)).ravel() > 0
    incidence, labels = incidence[:, inside], labels[inside]  # the particles in them
    n_cells = incidence.shape[0]
    counts = n_per_cell[n_per_cell >= min_count]

    with np.errstate(divide="ignore", invalid="ignore"):
        p, s2 = _fraction_and_variance(incidence, labels, n_classes)
        cov = np.sqrt(s2) / p
        cov_s = segregated_cov(p)
        if n_shuffles > 0:
            rng = np.random.default_rng(seed)
            shuffled_s2 = [_fraction_and_variance(incidence, rng.permutation(labels), n_classes)[1]
                           for _ in range(n_shuffles)]
            cov_r = np.mean(np.sqrt(shuffled_s2), axis=0) / p
        else:
            cov_r = random_cov_estimate(p, counts, len(labels))
        percent = 100.0 * (cov_s - cov) / (cov_s - cov_r)
        s0 = p * (1.0 - p)
        lacey = (s0 - s2) / (s0 - s0 / counts.mean())

    return MixingState(
        fraction=p,
        cov=cov,
        cov_s=cov_s,
        cov_r=cov_r,
        percent_mixed=percent,
        percent_mixed_mean=float(np.mean(percent)),
        lacey=lacey,
        lacey_mean=float(np.mean(lacey)),
        n_cells_used=n_cells,
    )


def mixing_rate(t: np.ndarray, percent_mixed: np.ndarray, window: float) -> np.ndarray:
    """Time derivative of the % mixed curve [%/s] by local least-squares lines.

    At each sample t_i a straight line is fitted to the points with |t - t_i| <= window/2
    [s] (t need not be uniform) and its slope returned. In the interior the bias is
    ~ y''' (window/2)^2 / 10; within window/2 of the ends the window is one-sided and
    the slope is biased by ~ y'' window/4.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(percent_mixed, dtype=float)
    rate = np.empty_like(t)
    for i, ti in enumerate(t):
        near = np.abs(t - ti) <= 0.5 * window
        dt = t[near] - t[near].mean()
        rate[i] = np.dot(dt, y[near] - y[near].mean()) / np.dot(dt, dt)
    return rate


def rate_per_revolution(rate: np.ndarray, rpm: float) -> np.ndarray:
    """Convert a rate per second into a rate per impeller revolution at rpm [rev/min]."""
    return np.asarray(rate) * 60.0 / rpm


def exponential_mixing_constant(n: np.ndarray, cov: np.ndarray, cov_r: np.ndarray) -> tuple[float, float]:
    """Mixing constant k [1/rev] of CoV(n) = CoV_r(n) + (CoV(0) - CoV_r(0)) exp(-k n) fitted by least
    squares to a CoV curve against revolutions n, and the fit's RMS residual [CoV units].

    One parameter: the curve starts at its own first value and decays to its random limit. k is
    found on a log grid from 1e-3 to 1e2 per revolution, then refined by golden-section search.
    """
    n, cov, cov_r = (np.asarray(a, dtype=float) for a in (n, cov, cov_r))
    amplitude = cov[0] - cov_r[0]

    def residual(log_k: float) -> float:
        return float(np.mean((cov_r + amplitude * np.exp(-np.exp(log_k) * n) - cov) ** 2))

    grid = np.linspace(np.log(1e-3), np.log(1e2), 400)
    i = int(np.argmin([residual(g) for g in grid]))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    golden = (np.sqrt(5) - 1) / 2
    for _ in range(60):
        a, b = hi - golden * (hi - lo), lo + golden * (hi - lo)
        lo, hi = (lo, b) if residual(a) < residual(b) else (a, hi)
    log_k = 0.5 * (lo + hi)
    return float(np.exp(log_k)), float(np.sqrt(residual(log_k)))
