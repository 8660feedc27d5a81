"""Grid coefficient of variation, % mixed, Lacey index, random limit and mixing rates.

Beds are cubic lattices with spacing A = 2^-9 m (~2 mm) and cells of 4A, so positions,
cell indices and quadrant boundaries are exact in binary floating point and every cell
holds the same number of particles.
"""
import numpy as np
import pytest

from mixerlab.analysis import (
    mixing_rate,
    mixing_state,
    quadrant_labels,
    random_cov_estimate,
    rate_per_revolution,
    segregated_cov,
)

A = 2.0**-9
CELL = 4 * A


def lattice(nx, nz):
    """nx * nx * nz points at ((i + 1/2) A, (j + 1/2) A, (k + 1/2) A), centred on the z axis in x, y."""
    i = np.arange(nx) - nx // 2
    k = np.arange(nz)
    gx, gy, gz = np.meshgrid(i, i, k, indexing="ij")
    return (np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()]) + 0.5) * A


def cov_scatter(n_cells):
    """Relative std of one CoV realisation over n_cells cells: S^2 ~ chi^2_(K-1)/(K-1) => 1/sqrt(2(K-1))."""
    return 1.0 / np.sqrt(2.0 * (n_cells - 1))


def test_segregated_quadrants_hit_the_segregated_limit():
    x = lattice(32, 16)  # 8 x 8 x 4 cells of 64 particles; quadrant edges lie on cell faces
    state = mixing_state(x, quadrant_labels(x), CELL, n_classes=4, seed=0)
    assert state.n_cells_used == 256
    np.testing.assert_allclose(state.fraction, 0.25, rtol=1e-15)
    np.testing.assert_allclose(state.cov_s, np.sqrt(3.0), rtol=1e-15)
    # every cell is pure, so CoV equals the segregated limit up to rounding, and nothing is mixed
    np.testing.assert_allclose(state.cov, state.cov_s, rtol=1e-12)
    np.testing.assert_allclose(state.percent_mixed, 0.0, atol=1e-9)
    np.testing.assert_allclose(state.lacey, 0.0, atol=1e-12)
    # random limit ~ CoV_s / sqrt(64) far below CoV_s, so the 0 % above is not a 0/0 accident
    assert np.all(state.cov_r < 0.2 * state.cov_s)


def test_half_space_split_two_classes():
    x = lattice(32, 16)
    labels = (x[:, 0] > 0).astype(int)
    state = mixing_state(x, labels, CELL, seed=1)
    np.testing.assert_allclose(state.cov, 1.0, rtol=1e-12)  # p = 1/2: sqrt((1-p)/p) = 1
    assert state.percent_mixed_mean == pytest.approx(0.0, abs=1e-9)


def test_pure_cells_with_uneven_occupancy_hit_the_segregated_limit():
    # count-weighted statistics: pure cells give CoV = sqrt((1-p)/p) exactly even when cell
    # counts differ (an unweighted mean over cells would not equal p here)
    rng = np.random.default_rng(11)
    x = rng.random((20_000, 3)) * np.array([40, 40, 10]) * A
    x[:, 0] = np.where(x[:, 0] < 12 * A, x[:, 0] * 0.5, x[:, 0])  # denser cells on the left
    labels = (x[:, 0] - x[:, 0].min() >= 3 * CELL).astype(int)  # split on a cell face
    state = mixing_state(x, labels, CELL, min_count=1, n_shuffles=0)
    p = np.bincount(labels) / len(labels)
    np.testing.assert_allclose(state.fraction, p, rtol=1e-12)
    np.testing.assert_allclose(state.cov, np.sqrt((1 - p) / p), rtol=1e-12)
    np.testing.assert_allclose(state.percent_mixed, 0.0, atol=1e-9)


def test_shuffled_labels_are_about_100_percent_mixed():
    x = lattice(32, 16)
    n_cells, n_mean, n_shuffles = 256, 64, 5
    labels = np.random.default_rng(2).permutation(quadrant_labels(x))
    state = mixing_state(x, labels, CELL, n_classes=4, n_shuffles=n_shuffles, seed=3)
    # error of % mixed: 100 * CoV_r/(CoV_s - CoV_r) * (scatter of CoV and of the mean of the shuffled CoV_r)
    ratio = 1.0 / (np.sqrt(n_mean) - 1.0)  # CoV_r / (CoV_s - CoV_r) with CoV_r = CoV_s / sqrt(n_mean)
    sigma = 100.0 * ratio * cov_scatter(n_cells) * np.sqrt(1.0 + 1.0 / n_shuffles)  # ~0.7 %
    np.testing.assert_allclose(state.percent_mixed, 100.0, atol=4 * sigma)
    # Lacey: M - 1 = (SR^2 - S^2)/(S0^2 - SR^2), relative scatter of S^2 is 2 * cov_scatter
    np.testing.assert_allclose(state.lacey, 1.0, atol=4 * 2 * cov_scatter(n_cells) / (n_mean - 1))


def test_reshuffled_random_limit_matches_analytic_estimate():
    x = lattice(64, 16)  # 16 x 16 x 4 = 1024 cells of 64
    n_cells, n_shuffles = 1024, 20
    labels = quadrant_labels(x)
    state = mixing_state(x, labels, CELL, n_classes=4, n_shuffles=n_shuffles, seed=4)
    expected = random_cov_estimate(state.fraction, np.full(n_cells, 64))
    # and, for uniform occupancy, the binomial estimate sqrt((1-p)/(p n)) to O(1/K)
    np.testing.assert_allclose(expected, np.sqrt(3.0 / 64), rtol=1.0 / n_cells)
    # mean of 20 shuffles: scatter cov_scatter/sqrt(20) ~ 0.5 %, Jensen bias 1/(4(K-1)) ~ 0.02 %
    tol = 4 * cov_scatter(n_cells) / np.sqrt(n_shuffles) + 1.0 / (4 * (n_cells - 1))
    np.testing.assert_allclose(state.cov_r, expected, rtol=tol)
    # n_shuffles=0 uses the estimate itself
    analytic = mixing_state(x, labels, CELL, n_classes=4, n_shuffles=0)
    np.testing.assert_allclose(analytic.cov_r, expected, rtol=1e-12)


def test_random_limit_estimate_holds_for_uneven_occupancy():
    # random positions: cell counts scatter (Poisson ~30) and boundary cells are partly filled
    rng = np.random.default_rng(5)
    x = rng.random((30_000, 3)) * np.array([40, 40, 10]) * A
    labels = rng.integers(0, 3, size=len(x))
    state = mixing_state(x, labels, CELL, n_shuffles=20, seed=6)
    ijk = np.floor((x - x.min(axis=0)) / CELL).astype(int)
    _, counts = np.unique(ijk, axis=0, return_counts=True)
    counts = counts[counts >= 10]
    assert state.n_cells_used == counts.size
    tol = 4 * cov_scatter(counts.size) / np.sqrt(20) + 1.0 / (4 * (counts.size - 1))
    np.testing.assert_allclose(state.cov_r, random_cov_estimate(state.fraction, counts), rtol=tol)


def test_under_filled_cells_are_excluded():
    x = lattice(16, 8)  # 4 x 4 x 2 = 32 cells of 64
    rng = np.random.default_rng(7)
    labels = np.where(rng.random(len(x)) < 0.3, 1, 0)
    # three class-1 strays in one far cell (beyond the bed, so the grid origin is unchanged)
    strays = x.max(axis=0) + np.array([[10, 10, 10], [10.2, 10, 10], [10, 10.2, 10]]) * CELL
    x_all = np.concatenate([x, strays])
    labels_all = np.concatenate([labels, [1, 1, 1]])
    with_strays = mixing_state(x_all, labels_all, CELL, min_count=10, seed=8)
    without = mixing_state(x, labels, CELL, min_count=10, seed=8)
    assert with_strays.n_cells_used == without.n_cells_used == 32
    for field in ("fraction", "cov", "cov_s", "cov_r", "percent_mixed", "lacey"):
        np.testing.assert_allclose(getattr(with_strays, field), getattr(without, field), rtol=1e-12)
    # the stray cell does count once min_count allows it, and it shifts the class fractions
    kept = mixing_state(x_all, labels_all, CELL, min_count=1, seed=8)
    assert kept.n_cells_used == 33
    assert kept.fraction[1] > without.fraction[1]


def test_uncoloured_particles_are_ignored():
    x = lattice(16, 8)
    labels = (x[:, 0] > 0).astype(int)
    extra = x[::7] + 0.25 * A  # inside the same cells
    state = mixing_state(np.concatenate([x, extra]), np.concatenate([labels, np.full(len(extra), -1)]), CELL, seed=9)
    reference = mixing_state(x, labels, CELL, seed=9)
    np.testing.assert_allclose(state.cov, reference.cov, rtol=1e-12)
    np.testing.assert_allclose(state.cov_r, reference.cov_r, rtol=1e-12)


def test_segregated_limit_formula():
    np.testing.assert_allclose(segregated_cov([0.5, 0.25, 0.1]), [1.0, np.sqrt(3.0), 3.0], rtol=1e-15)


def test_mixing_rate_of_exponential_approach():
    tau, window = 1.5, 0.5
    t = np.arange(0.0, 8.0, 0.02)
    y = 100.0 * (1.0 - np.exp(-t / tau))
    rate = mixing_rate(t, y, window)
    exact = 100.0 / tau * np.exp(-t / tau)
    interior = (t >= window / 2) & (t <= t[-1] - window / 2)
    # local-line bias y'''/y' (window/2)^2 / 10 = (0.25/1.5)^2 / 10 ~ 0.28 %
    np.testing.assert_allclose(rate[interior], exact[interior], rtol=0.005)
    assert np.all(np.isfinite(rate))
    # uneven sampling of a straight line: the slope is exact everywhere
    tu = np.sort(np.random.default_rng(10).random(300)) * 8.0
    np.testing.assert_allclose(mixing_rate(tu, 3.0 * tu + 1.0, window), 3.0, rtol=1e-9)


def test_rate_per_revolution():
    # at 100 rpm one revolution takes 0.6 s
    assert rate_per_revolution(10.0, 100.0) == pytest.approx(6.0, rel=1e-15)


def test_exponential_mixing_constant_recovers_a_known_decay():
    """A CoV decaying at k = 0.35 / rev onto a noisy random limit, with 1 % noise: k within 3 %."""
    from mixerlab.analysis import exponential_mixing_constant

    rng = np.random.default_rng(3)
    n = np.linspace(0, 13, 261)
    cov_r = 0.3 + 0.01 * rng.normal(size=n.size)
    cov = 0.3 + 1.4 * np.exp(-0.35 * n) + 0.017 * rng.normal(size=n.size)
    cov[0] = 1.7
    k, rms = exponential_mixing_constant(n, cov, cov_r)
    assert k == pytest.approx(0.35, rel=0.03)
    assert 0.01 < rms < 0.03  # the noise put in
    fast, _ = exponential_mixing_constant(n, 0.3 + 1.4 * np.exp(-40 * n), np.full(n.size, 0.3))
    assert fast > 10  # mixed within the first frame: a large k, not a grid edge at the slow end


def _blobs(n_per_class: int, gap: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """Two classes in two cubes of side 1 [m], `gap` [m] apart along x."""
    a = rng.uniform(0, 1, (n_per_class, 3))
    b = rng.uniform(0, 1, (n_per_class, 3)) + [1 + gap, 0, 0]
    return np.vstack([a, b]), np.repeat([0, 1], n_per_class)


def test_centred_regions_give_the_segregated_limit_when_no_region_straddles_two_classes():
    """Regions centred at grid points (the paper's local averages) overlap, but where the classes lie
    farther apart than a region's diameter every region is pure: CoV = CoV_s, 0 % mixed."""
    x, labels = _blobs(4000, gap=0.5, rng=np.random.default_rng(1))
    state = mixing_state(x, labels, 0.2, n_classes=2, n_shuffles=3, seed=0, regions="centred")
    np.testing.assert_allclose(state.cov, state.cov_s, rtol=1e-12)
    assert abs(state.percent_mixed_mean) < 1e-9


def test_centred_regions_of_shuffled_labels_give_the_random_limit_and_its_estimate():
    """Labels drawn at random: about 100 % mixed (the shuffled limit's own scatter, ~1/sqrt(2K) of
    CoV_r relative, is a few %), and the estimate for overlapping regions, (K N - M)/((N - 1) M),
    matches the mean of the shuffles to 2 %."""
    rng = np.random.default_rng(2)
    x = rng.uniform(0, 1, (20000, 3))
    labels = rng.integers(0, 4, len(x))
    shuffled = mixing_state(x, labels, 0.2, n_classes=4, n_shuffles=20, seed=3, regions="centred")
    estimated = mixing_state(x, labels, 0.2, n_classes=4, n_shuffles=0, regions="centred")
    assert shuffled.n_cells_used > 500
    np.testing.assert_allclose(estimated.cov_r, shuffled.cov_r, rtol=0.02)
    assert abs(shuffled.percent_mixed_mean - 100) < 5
    cells = mixing_state(x, labels, 0.2, n_classes=4, n_shuffles=0)
    np.testing.assert_allclose(estimated.cov_r, cells.cov_r, rtol=0.25)  # similar region sizes, similar limit
