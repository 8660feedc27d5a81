"""Centroids, angular-velocity profiles, Knight's omega_D and unit conversions."""
import numpy as np
import pytest

from mixerlab.analysis import (
    angular_velocity_profile,
    centroid_radius_in_diameters,
    centroids,
    core_layer_profile,
    knight_omega,
    rad_s_to_rpm,
    rpm_to_rad_s,
)

R = 0.05


def disc_points(n, rng, r_max=R):
    r = r_max * np.sqrt(rng.random(n))
    phi = 2 * np.pi * rng.random(n)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), 0.025 * rng.random(n)])


def rigid_rotation(x, omega_z, vz=0.0):
    """v = Omega x r for Omega = (0, 0, omega_z), plus a uniform vertical velocity."""
    return np.column_stack([-omega_z * x[:, 1], omega_z * x[:, 0], np.full(len(x), vz)])


def test_rigid_rotation_gives_flat_profile():
    x = disc_points(5000, np.random.default_rng(0))
    omega = 10.47
    r, w, counts = angular_velocity_profile(x, rigid_rotation(x, omega, vz=0.3), R, n_bins=10)
    assert np.allclose(r, (np.arange(10) + 0.5) / 10)
    assert counts.sum() == 5000
    np.testing.assert_allclose(w, omega, rtol=1e-12)


def test_profile_pools_frames_and_accepts_stacked_or_listed_frames():
    rng = np.random.default_rng(1)
    x = disc_points(2000, rng)
    # two frames, same positions, rotating at 4 and 6 rad/s: every bin averages to 5
    frames_x = np.stack([x, x])
    frames_v = np.stack([rigid_rotation(x, 4.0), rigid_rotation(x, 6.0)])
    _, w_stacked, n_stacked = angular_velocity_profile(frames_x, frames_v, R, n_bins=8)
    np.testing.assert_allclose(w_stacked, 5.0, rtol=1e-12)
    assert n_stacked.sum() == 4000
    # frames of different sizes given as a list: pooled over all samples
    x2 = disc_points(500, rng)
    _, w_list, n_list = angular_velocity_profile([x, x2], [rigid_rotation(x, 4.0), rigid_rotation(x2, 4.0)], R, n_bins=8)
    np.testing.assert_allclose(w_list, 4.0, rtol=1e-12)
    assert n_list.sum() == 2500


def test_empty_bins_are_nan_and_axis_particles_dropped():
    x = disc_points(3000, np.random.default_rng(2), r_max=0.45 * R)
    x[0] = [0.0, 0.0, 0.01]  # on the axis: omega undefined, must not give inf/NaN in bin 0
    _, w, counts = angular_velocity_profile(x, rigid_rotation(x, 2.0), R, n_bins=10)
    assert counts.sum() == 2999
    assert np.all(np.isfinite(w[:5])) and np.all(np.isnan(w[5:]))


def test_differential_rotation_profile():
    # omega(r) = 8 (1 - r/R) is linear in r, so each bin's mean is the profile at the bin's mean radius
    x = disc_points(20000, np.random.default_rng(3))
    s = np.hypot(x[:, 0], x[:, 1]) / R
    v = np.column_stack([-x[:, 1], x[:, 0], np.zeros(len(x))]) * (8.0 * (1 - s))[:, None]
    _, w, _ = angular_velocity_profile(x, v, R, n_bins=5)
    bin_of = np.minimum((s * 5).astype(int), 4)
    expected = [8.0 * (1 - s[bin_of == b].mean()) for b in range(5)]
    np.testing.assert_allclose(w, expected, rtol=1e-10)
    assert np.all(np.diff(w) < 0)


def test_centroid_of_symmetric_set_is_on_axis():
    rng = np.random.default_rng(4)
    base = disc_points(100, rng)
    # the set and its copies rotated by 90, 180, 270 degrees about z
    copies = [base]
    for _ in range(3):
        b = copies[-1]
        copies.append(np.column_stack([-b[:, 1], b[:, 0], b[:, 2]]))
    x = np.concatenate(copies)
    c = centroids(x, np.zeros(len(x), dtype=int), 1)
    assert np.hypot(c[0, 0], c[0, 1]) < 1e-15
    assert c[0, 2] == pytest.approx(base[:, 2].mean(), rel=1e-12)
    assert centroid_radius_in_diameters(x, np.zeros(len(x), dtype=int), 1, 1.5e-3)[0] < 1e-12


def test_centroid_radius_in_diameters_and_empty_class():
    d = 1.5e-3
    x = np.array([[3 * d, 4 * d, 0.0], [3 * d, 4 * d, 0.01], [-1.0, 0.0, 0.0]])
    labels = np.array([0, 0, 1])
    rad = centroid_radius_in_diameters(x, labels, 3, d)
    assert rad[0] == pytest.approx(5.0, rel=1e-12)  # 3-4-5 triangle
    assert rad[1] == pytest.approx(1.0 / d, rel=1e-12)
    assert np.isnan(rad[2])  # class 2 has no members


def test_knight_omega_and_rpm_conversions():
    # R = 0.07 m: 7 * 9.81 / (9 * 0.07) = 109 s^-2, omega_D = sqrt(109) = 10.440 rad/s (~99.7 rpm)
    assert knight_omega(0.07) == pytest.approx(np.sqrt(109.0), rel=1e-12)
    # the bed turns more slowly in a wider shell
    assert knight_omega(0.14) == pytest.approx(knight_omega(0.07) / np.sqrt(2), rel=1e-12)
    assert rpm_to_rad_s(100.0) == pytest.approx(10.471975511965976, rel=1e-12)
    assert rad_s_to_rpm(rpm_to_rad_s(37.0)) == pytest.approx(37.0, rel=1e-12)


def test_core_layers_of_a_bed_rolling_on_its_first_layer():
    """A floor turning at W0 under a rigid bed at W1 < W0: the first layer's centres move at the mean
    of the two, and rolling without slip spins each sphere about r_hat at (u_floor - u_bed) / d."""
    rng = np.random.default_rng(3)
    d, W0, W1 = 0.0015, 10.47, 7.0
    x = disc_points(20000, rng, r_max=R)
    x[:, 2] = d * (rng.integers(0, 4, len(x)) + rng.random(len(x)))   # layers 0..3
    first = x[:, 2] < d
    v = rigid_rotation(x, W1)
    v[first] = rigid_rotation(x[first], 0.5 * (W0 + W1))
    r = np.hypot(x[:, 0], x[:, 1])
    w = np.zeros_like(x)
    spin = (W0 - W1) * r[first] / d                                     # (u_floor - u_bed) / d
    w[first, 0], w[first, 1] = spin * x[first, 0] / r[first], spin * x[first, 1] / r[first]
    w[:, 2] = rng.normal(0, 5, len(x))                                  # spin about z does not count
    omega, spin_r, counts = core_layer_profile(x, v, w, R, d, n_layers=5)
    core = r < 0.5 * R
    assert counts.tolist() == [int(np.sum(core & (np.floor(x[:, 2] / d) == k))) for k in range(5)]
    assert counts[4] == 0 and np.isnan(omega[4]) and np.isnan(spin_r[4])
    assert omega[0] == pytest.approx(0.5 * (W0 + W1), rel=1e-12)
    assert omega[1:4] == pytest.approx([W1] * 3, rel=1e-12)
    # the mean of (W0 - W1) r / d over the core's first layer, r uniform in area on [0, R/2]: 2/3 R/2
    assert spin_r[0] == pytest.approx(np.mean(spin[core[first]]), rel=1e-12)
    assert spin_r[0] == pytest.approx((W0 - W1) * (2 / 3) * 0.5 * R / d, rel=0.03)  # 3 sd of a mean of ~1250 r
    assert spin_r[1:4] == pytest.approx([0, 0, 0], abs=1e-12)
    # frames pooled as a list of arrays give the same as one array
    halves = [slice(0, 10000), slice(10000, None)]
    pooled = core_layer_profile([x[h] for h in halves], [v[h] for h in halves], [w[h] for h in halves], R, d, 5)
    assert np.allclose(pooled[0][:4], omega[:4], rtol=1e-12) and (pooled[2] == counts).all()


def test_the_beds_bulk_rotation_is_its_particles_mean_angular_velocity():
    """RunAnalysis.bulk_omega_ratio from the binned profile equals the brute-force mean of every
    particle's omega_z over the impeller's omega (the paper's "bulk circulation rate", line 151)."""
    from types import SimpleNamespace

    from mixerlab.report.measures import RunAnalysis

    x = disc_points(20000, np.random.default_rng(5))
    s = np.hypot(x[:, 0], x[:, 1]) / R
    v = np.column_stack([-x[:, 1], x[:, 0], np.zeros(len(x))]) * (4.0 * (1 - s) ** 2)[:, None]
    _, w, counts = angular_velocity_profile(x, v, R, n_bins=20)
    spin = rpm_to_rad_s(100.0)
    bulk = RunAnalysis.bulk_omega_ratio.fget(SimpleNamespace(rpm=100.0, omega=w, omega_counts=counts))
    assert bulk == pytest.approx(np.mean(4.0 * (1 - s) ** 2) / spin, rel=1e-10)
