"""Dominant frequency of a detrended, windowed, zero-padded spectrum."""
import numpy as np
import pytest

from mixerlab.analysis import as_impeller_multiple, dominant_frequency
from mixerlab.analysis.signals import spectral_peaks


def blade_ripple(t, rng, noise=0.01):
    """CoV-like signal: exponential decay, 2.5 Hz ripple of amplitude 0.05, gaussian noise."""
    return 0.2 + 1.5 * np.exp(-t / 1.5) + 0.05 * np.sin(2 * np.pi * 2.5 * t + 0.7) + noise * rng.standard_normal(t.size)


def test_recovers_ripple_on_decaying_trend():
    t = np.arange(0.0, 8.0, 1 / 50)
    f, amp, _ = dominant_frequency(t, blade_ripple(t, np.random.default_rng(0)))
    # bin spacing 1/8 s = 0.125 Hz; interpolation is good to a small fraction of it
    assert f == pytest.approx(2.5, abs=0.05)
    # noise on the amplitude: sigma * sqrt(6/N) = 0.01 * sqrt(6/400) = 0.0012, i.e. 2.4 %
    assert amp == pytest.approx(0.05, rel=0.1)


def test_non_uniform_sampling_and_fmin():
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0.0, 8.0, 400))
    y = blade_ripple(t, rng) + 0.2 * np.sin(2 * np.pi * 0.4 * t)  # a slow, stronger wobble
    f_all, *_ = dominant_frequency(t, y)
    assert f_all == pytest.approx(0.4, abs=0.05)
    f, amp, _ = dominant_frequency(t, y, fmin=1.0)
    assert f == pytest.approx(2.5, abs=0.05)
    # linear interpolation across the uneven gaps attenuates the ripple by a few %
    assert amp == pytest.approx(0.05, rel=0.15)


def test_noise_free_sinusoid_is_sub_bin_accurate():
    t = np.arange(0.0, 8.0, 1 / 50)
    f, amp, _ = dominant_frequency(t, 0.3 * np.cos(2 * np.pi * 1.37 * t))
    assert f == pytest.approx(1.37, abs=0.005)  # bin is 0.125 Hz, zero-padded to 0.0156 Hz
    assert amp == pytest.approx(0.3, rel=0.01)


def test_impeller_multiple():
    # the paper's 2.5 Hz at 100 rpm (1.667 Hz) is 1.5 times the blade rotation rate
    assert as_impeller_multiple(2.5, 100.0) == pytest.approx(1.5, rel=1e-12)


def test_white_noise_false_alarms_are_uniform_and_a_line_is_not_noise():
    """The false alarm of a white-noise record is uniform on (0, 1]: over 400 records, the share under
    each level p is p to within 3 binomial standard deviations, sqrt(p (1 - p) / 400). A 2.5 Hz line
    of amplitude 1 in unit noise stands above every surrogate (1 / 500)."""
    rng = np.random.default_rng(2)
    t = np.arange(0.0, 8.0, 1 / 20)
    alarms = np.array([dominant_frequency(t, rng.standard_normal(t.size) + np.exp(-t), fmin=0.8).false_alarm
                       for _ in range(400)])
    for p in (0.05, 0.2, 0.5):
        assert abs(np.mean(alarms <= p) - p) < 3 * np.sqrt(p * (1 - p) / 400)
    peak = dominant_frequency(t, np.sin(2 * np.pi * 2.5 * t) + rng.standard_normal(t.size), fmin=0.8)
    assert peak.hz == pytest.approx(2.5, abs=0.1) and peak.false_alarm == pytest.approx(1 / 500)


def test_several_series_pool_their_power_and_their_false_alarm_is_still_uniform():
    """Four series sharing a 2.5 Hz line, each at its own phase, in unit noise of their own: the pooled
    spectrum finds the line where no series alone does (at this noise), and the false alarm of four white-noise
    series is uniform on (0, 1], as for one (3 binomial standard deviations over 400 records)."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 8.0, 1 / 20)
    phases = rng.uniform(0, 2 * np.pi, 4)
    rows = 0.4 * np.sin(2 * np.pi * 2.5 * t + phases[:, None]) + rng.standard_normal((4, t.size))
    pooled = dominant_frequency(t, rows, fmin=0.8)
    assert pooled.hz == pytest.approx(2.5, abs=0.05) and pooled.false_alarm < 0.01
    assert pooled.amplitude == pytest.approx(0.4, rel=0.3)
    assert min(dominant_frequency(t, row, fmin=0.8).false_alarm for row in rows) > 0.05  # none alone stands out here
    alarms = np.array([dominant_frequency(t, rng.standard_normal((4, t.size)), fmin=0.8).false_alarm
                       for _ in range(400)])
    for p in (0.05, 0.2, 0.5):
        assert abs(np.mean(alarms <= p) - p) < 3 * np.sqrt(p * (1 - p) / 400)


def test_spectral_peaks_give_two_lines_and_their_power_ratio():
    """Two lines, 0.5 at 2.5 Hz and 0.3 at 3.3 Hz (6.4 bins apart over 8 s): both, the second at
    (0.3 / 0.5)^2 = 0.36 of the first's power; one line alone: its Hann window's first sidelobe
    (-31.5 dB, 0.0007) is the next peak."""
    t = np.arange(0.0, 8.0, 1 / 20)
    two = 0.5 * np.sin(2 * np.pi * 2.5 * t) + 0.3 * np.sin(2 * np.pi * 3.3 * t + 1.0)
    (f1, p1), (f2, p2) = spectral_peaks(t, two, fmin=0.8)
    assert (f1, p1) == (pytest.approx(2.5, abs=0.01), 1.0)
    assert f2 == pytest.approx(3.3, abs=0.01) and p2 == pytest.approx(0.36, rel=0.05)
    (f1, _), (_, sidelobe) = spectral_peaks(t, np.sin(2 * np.pi * 2.5 * t), fmin=0.8)
    assert f1 == pytest.approx(2.5, abs=0.005) and sidelobe < 1e-3
