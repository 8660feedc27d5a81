"""Dominant oscillation frequency of a time series (e.g. blade-passage ripples on a CoV or centroid curve)."""
from __future__ import annotations

import numpy as np


def dominant_frequency(
    t: np.ndarray,
    y: np.ndarray,
    fmin: float | None = None,
    detrend_degree: int = 3,
    pad_factor: int = 8,
) -> tuple[float, float]:
    """Frequency [Hz] and amplitude [units of y] of the highest spectral peak.

    Steps: resample onto a uniform grid of len(t) points with np.interp (so t may be
    non-uniform, increasing); subtract a least-squares polynomial of degree
    detrend_degree in time (removes smooth trends such as an exponential decay over the
    record; their residual leaks only into the lowest frequencies, which fmin [Hz] can
    exclude); apply a Hann window; zero-pad to pad_factor times the length; rFFT.
    The peak (above fmin, DC excluded) is refined by a parabola through the log
    magnitudes of the three bins around it (exact for a Gaussian-like peak, sub-bin
    accurate for Hann). The amplitude is that of a sinusoid: 2 |X| / sum(window).
    """
    t = np.asarray(t, dtype=float)
    n = t.size
    tu = np.linspace(t[0], t[-1], n)
    dt = tu[1] - tu[0]
    yu = np.interp(tu, t, np.asarray(y, dtype=float))
    s = (tu - tu[0]) / (tu[-1] - tu[0])
    yu = yu - np.polyval(np.polyfit(s, yu, detrend_degree), s)

    window = np.hanning(n)
    n_fft = pad_factor * n
    magnitude = np.abs(np.fft.rfft(yu * window, n_fft))
    freqs = np.fft.rfftfreq(n_fft, dt)

    allowed = freqs > (0.0 if fmin is None else fmin)
    k = int(np.argmax(np.where(allowed, magnitude, -np.inf)))
    peak_bin, peak_mag = float(k), magnitude[k]
    if 0 < k < magnitude.size - 1 and allowed[k - 1]:
        a, b, c = np.log(magnitude[k - 1 : k + 2])
        delta = 0.5 * (a - c) / (a - 2.0 * b + c)
        peak_bin, peak_mag = k + delta, np.exp(b - 0.25 * (a - c) * delta)
    return peak_bin / (n_fft * dt), 2.0 * peak_mag / window.sum()


def as_impeller_multiple(frequency: float, rpm: float) -> float:
    """Express a frequency [Hz] as a multiple of the impeller rotation frequency rpm/60 [Hz]."""
    return frequency / (rpm / 60.0)
