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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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


def random_cov_estimate(p: np.ndarray, cell_counts: np.ndarray) -> np.ndarray:
    """Expected CoV of randomly reshuffled labels: sqrt((1-p)/p * (K-1)/(N-1)).

    Reshuffling draws each cell's n_k labels without replacement from N, so
    Var(f_k) = p(1-p)/n_k * (N-n_k)/(N-1) and E[S^2] = sum_k n_k Var(f_k)/N
    = p(1-p)(K-1)/(N-1) exactly, for any occupancy. For large N this is the
    binomial estimate p(1-p)/n_mean with n_mean = N/K. The value returned is
    sqrt(E[S^2])/p; the mean of the shuffled CoV lies below it by a relative
    ~1/(4(K-1)) (Jensen), negligible next to its scatter ~1/sqrt(2(K-1)).
    """
    counts = np.asarray(cell_counts)
    k, n = counts.size, counts.sum()
    p = np.asarray(p, dtype=float)
    return np.sqrt((1.0 - p) / p * (k - 1) / (n - 1))


def _cell_index(x: np.ndarray, cell_size: float) -> np.ndarray:
    """Flat index of the cubic cell of each particle; the grid starts at the bounding-box minimum."""
    ijk = np.floor((x - x.min(axis=0)) / cell_size).astype(np.int64)
    return np.ravel_multi_index(ijk.T, ijk.max(axis=0) + 1)


def _fraction_and_variance(cell: np.ndarray, labels: np.ndarray, n_cells: int, n_classes: int):
    """Class fractions p and count-weighted variance S^2 of the cell fractions about p, per class."""
    flat = np.bincount(cell * n_classes + labels, minlength=n_cells * n_classes)
    counts = flat.reshape(n_cells, n_classes)  # particles of each class per cell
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
) -> MixingState:
    """Mixing indices of one frame on a grid of cubic cells of side cell_size [m].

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

    _, cell, n_per_cell = np.unique(_cell_index(x, cell_size), return_inverse=True, return_counts=True)
    used_cells = n_per_cell >= min_count
    used = used_cells[cell]
    cell = np.cumsum(used_cells)[cell[used]] - 1  # compact indices 0..K-1 of the used cells
    labels = labels[used]
    n_cells = int(used_cells.sum())
    counts = n_per_cell[used_cells]

    with np.errstate(divide="ignore", invalid="ignore"):
        p, s2 = _fraction_and_variance(cell, labels, n_cells, n_classes)
        cov = np.sqrt(s2) / p
        cov_s = segregated_cov(p)
        if n_shuffles > 0:
            rng = np.random.default_rng(seed)
            shuffled_s2 = [
                _fraction_and_variance(cell, rng.permutation(labels), n_cells, n_classes)[1]
                for _ in range(n_shuffles)
            ]
            cov_r = np.mean(np.sqrt(shuffled_s2), axis=0) / p
        else:
            cov_r = random_cov_estimate(p, counts)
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
