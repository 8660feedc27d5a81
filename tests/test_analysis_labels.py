"""Colour labels: quadrants, equal-area annuli and height layers."""
import numpy as np

from mixerlab.analysis import annulus_labels, layer_labels, quadrant_labels

R = 0.05


def uniform_disc(n, rng):
    """n points uniform in the disc of radius R (r = R sqrt(u)), z uniform in [0, 0.025]."""
    r = R * np.sqrt(rng.random(n))
    phi = 2 * np.pi * rng.random(n)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), 0.025 * rng.random(n)])


def binomial_tolerance(n, p, sigmas=5.0):
    """Count tolerance: sigmas standard deviations of a binomial(n, p) count."""
    return sigmas * np.sqrt(n * p * (1 - p))


def test_quadrants_sector_order_and_offset():
    # one point in the middle of each sector, anticlockwise from +x
    phi = np.deg2rad([45.0, 135.0, 225.0, 315.0])
    x = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(4)])
    assert quadrant_labels(x).tolist() == [0, 1, 2, 3]
    # rotating the start by +90 degrees shifts every label back by one
    assert quadrant_labels(x, angle0=np.pi / 2).tolist() == [3, 0, 1, 2]
    assert quadrant_labels(x).dtype == np.int32


def test_quadrants_equal_counts_in_uniform_disc():
    n = 40_000
    x = uniform_disc(n, np.random.default_rng(1))
    counts = np.bincount(quadrant_labels(x, angle0=0.3), minlength=4)
    assert counts.size == 4
    assert np.all(np.abs(counts - n / 4) < binomial_tolerance(n, 0.25))


def test_annuli_are_equal_area():
    n = 40_000
    x = uniform_disc(n, np.random.default_rng(2))
    labels = annulus_labels(x, R, n=4)
    assert labels.dtype == np.int32
    counts = np.bincount(labels, minlength=4)
    assert counts.size == 4
    # equal-width (not equal-area) rings would hold 1/16, 3/16, 5/16, 7/16 of the points
    assert np.all(np.abs(counts - n / 4) < binomial_tolerance(n, 0.25))


def test_annulus_boundaries_at_r_sqrt_k_over_n():
    r = R * np.sqrt(np.array([1, 2, 3]) / 4.0)
    x = np.column_stack([np.concatenate([r * (1 - 1e-9), r * (1 + 1e-9)]), np.zeros(6), np.zeros(6)])
    assert annulus_labels(x, R, n=4).tolist() == [0, 1, 2, 1, 2, 3]
    # the wall itself and anything outside go to the outermost ring
    assert annulus_labels(np.array([[R, 0, 0], [0, 1.5 * R, 0]]), R).tolist() == [3, 3]


def test_layers_on_uniform_column():
    # 400 particles equally spaced in height between 0 and 0.04 m: exactly 100 per layer
    z = (np.arange(400) + 0.5) * 1e-4
    x = np.column_stack([np.zeros_like(z), np.zeros_like(z), z])
    labels = layer_labels(x, n=4, z_top=0.04)
    assert labels.dtype == np.int32
    assert np.bincount(labels).tolist() == [100, 100, 100, 100]
    assert np.all(np.diff(labels) >= 0)  # bottom layer is 0, labels grow upwards
    # default top = highest particle: the top particle is in the top layer, not a fifth one
    assert layer_labels(x, n=4).max() == 3
