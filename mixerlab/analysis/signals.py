"""Oscillations of a time series, or of several sampled together (e.g. blade-passage ripples on a CoV
or on each quadrant's centroid curve): the dominant frequency, its amplitude, and how likely noise
alone would give a peak that high."""
from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

SURROGATES = 499  # white-noise series the false alarm is judged against


class Peak(NamedTuple):
    """The highest spectral peak of a series."""

    hz: float           # its frequency [Hz]
    amplitude: float    # that of a sinusoid [units of y]
    false_alarm: float  # the share of white-noise series whose highest peak stands as high over their median


def dominant_frequency(
    t: np.ndarray,
    y: np.ndarray,
    fmin: float | None = None,
    detrend_degree: int = 3,
    pad_factor: int = 8,
) -> Peak:
    """The highest spectral peak of y(t) above fmin [Hz] (DC excluded). y is one series (n,) or k
    series sampled at the same t (k, n), whose powers are averaged: a line they share stands out of
    their separate noise, whatever its phase in each (the mean of the series would cancel a line
    that is out of phase between them).

    Steps: resample each series onto a uniform grid of len(t) points with np.interp (so t may be
    non-uniform, increasing); subtract a least-squares polynomial of degree
    detrend_degree in time (removes smooth trends such as an exponential decay over the
    record; their residual leaks only into the lowest frequencies, which fmin [Hz] can
    exclude); apply a Hann window; zero-pad to pad_factor times the length; rFFT; average the k
    powers. The peak is refined by a parabola through the log magnitudes of the three bins around
    it (exact for a Gaussian-like peak, sub-bin accurate for Hann). The amplitude is that
    of a sinusoid (the rms over the k series): 2 |X| / sum(window).

    The false alarm tests the peak against white noise: its height over the band's median power
    (bins above fmin), beside the same ratio in SURROGATES sets of k series of white noise of the
    same length put through the same steps: (m + 1) / (SURROGATES + 1), where m of them stand as
    high. Noise redder than white over the band makes it optimistic, and so does
    noise that the k series share.
    """
    bin_hz, magnitude, allowed, k_rows = _pooled(t, y, fmin, detrend_degree, pad_factor)
    k = int(np.argmax(np.where(allowed, magnitude, -np.inf)))
    peak_bin, peak_mag = _refined(magnitude, allowed, k)
    height = _peak_over_median(magnitude[None, allowed])[0]
    n = len(t)
    noise = _noise_heights(n, k_rows, detrend_degree, pad_factor * n, int(np.argmax(allowed)))
    false_alarm = (noise.size - np.searchsorted(noise, height) + 1) / (SURROGATES + 1)
    return Peak(peak_bin * bin_hz, 2.0 * peak_mag / np.hanning(n).sum(), float(false_alarm))


def spectral_peaks(t: np.ndarray, y: np.ndarray, fmin: float | None = None, count: int = 2,
                   detrend_degree: int = 3, pad_factor: int = 8) -> list[tuple[float, float]]:
    """The `count` highest local maxima of dominant_frequency's spectrum above fmin, highest first:
    (frequency [Hz], power over the highest's). A series whose line is split in two, or that holds two
    lines, shows both; one line alone shows its window's sidelobes (under 0.001)."""
    bin_hz, magnitude, allowed, _ = _pooled(t, y, fmin, detrend_degree, pad_factor)
    inner = np.flatnonzero(allowed[1:-1] & (magnitude[1:-1] > magnitude[:-2]) & (magnitude[1:-1] >= magnitude[2:])) + 1
    tops = sorted((_refined(magnitude, allowed, int(k)) for k in inner), key=lambda p: -p[1])[:count]
    return [(b * bin_hz, (m / tops[0][1]) ** 2) for b, m in tops]


def _pooled(t, y, fmin, detrend_degree, pad_factor) -> tuple[float, np.ndarray, np.ndarray, int]:
    """(the padded spectrum's bin width [Hz], the rms magnitude over the series, the bins above fmin,
    the number of series) of y(t) after dominant_frequency's steps."""
    t = np.asarray(t, dtype=float)
    rows = np.atleast_2d(np.asarray(y, dtype=float))
    n = t.size
    tu = np.linspace(t[0], t[-1], n)
    dt = tu[1] - tu[0]
    n_fft = pad_factor * n
    allowed = np.fft.rfftfreq(n_fft, dt) > (0.0 if fmin is None else fmin)
    resampled = np.array([np.interp(tu, t, row) for row in rows])
    magnitude = np.sqrt(np.mean(np.abs(_spectrum(resampled, detrend_degree, n_fft)) ** 2, axis=0))
    return 1.0 / (n_fft * dt), magnitude, allowed, len(rows)


def _refined(magnitude: np.ndarray, allowed: np.ndarray, k: int) -> tuple[float, float]:
    """(bin, magnitude) of the peak at bin k, refined by a parabola through the log magnitudes of
    the three bins around it."""
    if 0 < k < magnitude.size - 1 and allowed[k - 1]:
        a, b, c = np.log(magnitude[k - 1 : k + 2])
        delta = 0.5 * (a - c) / (a - 2.0 * b + c)
        return k + delta, float(np.exp(b - 0.25 * (a - c) * delta))
    return float(k), float(magnitude[k])


def _spectrum(rows: np.ndarray, detrend_degree: int, n_fft: int) -> np.ndarray:
    """rFFT of each row (uniformly sampled) less its polynomial trend, Hann-windowed, zero-padded to n_fft."""
    rows = np.atleast_2d(rows)
    v = np.polynomial.polynomial.polyvander(np.linspace(0.0, 1.0, rows.shape[1]), detrend_degree)
    detrended = rows - (v @ np.linalg.lstsq(v, rows.T, rcond=None)[0]).T
    return np.fft.rfft(detrended * np.hanning(rows.shape[1]), n_fft, axis=1)


@functools.lru_cache(maxsize=64)
def _noise_heights(n: int, k: int, detrend_degree: int, n_fft: int, first_bin: int) -> np.ndarray:
    """The sorted peak-over-median heights of SURROGATES sets of k white-noise series of n samples
    (their powers averaged, as dominant_frequency's), from first_bin up."""
    noise = np.random.default_rng(0).standard_normal((SURROGATES * k, n))
    power = (np.abs(_spectrum(noise, detrend_degree, n_fft)) ** 2).reshape(SURROGATES, k, -1).mean(axis=1)
    return np.sort(_peak_over_median(np.sqrt(power[:, first_bin:])))


def _peak_over_median(magnitude: np.ndarray) -> np.ndarray:
    """Each row's highest power over its median power."""
    power = magnitude**2
    return power.max(axis=1) / np.median(power, axis=1)


def ripple(t: np.ndarray, y: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(t, y less its running mean over period_s [s]) on the samples where that mean is whole: a
    trend slower than one period goes, an oscillation at the period or faster stays."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    width = max(3, round(period_s / float(np.median(np.diff(t)))))
    if len(y) <= 2 * width:
        return t[:0], y[:0]
    trend = np.convolve(y, np.ones(width) / width, mode="valid")
    start = (width - 1) // 2
    return t[start:start + len(trend)], y[start:start + len(trend)] - trend


def as_impeller_multiple(frequency: float, rpm: float) -> float:
    """Express a frequency [Hz] as a multiple of the impeller rotation frequency rpm/60 [Hz]."""
    return frequency / (rpm / 60.0)
