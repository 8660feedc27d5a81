"""Error bars over seed ensembles: mean with a Student t interval, and Welch's difference of two means.

    mean_interval([81.2, 79.5, 83.0])           # Interval(n=3, mean=81.23, sd=1.75, low=76.9, high=85.6)
    welch_difference(setting, reference)         # Difference(diff, low, high, df); .counts: excludes 0

The t quantiles are scipy.stats.t's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


LEVEL = 0.95


def t_quantile(p: float, df: float) -> float:
    """The t with P(T <= t) = p of Student's t with df (> 0, not necessarily whole) degrees of freedom."""
    from scipy.stats import t as student_t  # here: scipy.stats takes ~1 s to import, and most commands need none

    return float(student_t.ppf(p, df))


@dataclass(frozen=True)
class Interval:
    """n values: mean, sample standard deviation and the two-sided t interval of the mean (NaN for n < 2)."""

    n: int
    mean: float
    sd: float
    low: float
    high: float


@dataclass(frozen=True)
class Difference:
    """Difference of two means with its Welch interval; it counts only when the interval excludes 0."""

    diff: float
    low: float
    high: float
    df: float

    @property
    def counts(self) -> bool:
        return self.low > 0.0 or self.high < 0.0


def _mean_sd(values: list[float]) -> tuple[int, float, float]:
    n = len(values)
    mean = sum(values) / n if n else math.nan
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else math.nan
    return n, mean, sd


def mean_interval(values: list[float], level: float = LEVEL) -> Interval:
    """Mean of values and its Student t interval at level (two-sided)."""
    n, mean, sd = _mean_sd(values)
    if n < 2:
        return Interval(n, mean, sd, math.nan, math.nan)
    half = t_quantile(0.5 + 0.5 * level, n - 1) * sd / math.sqrt(n)
    return Interval(n, mean, sd, mean - half, mean + half)


def welch_difference(a: list[float], b: list[float], level: float = LEVEL) -> Difference:
    """mean(a) - mean(b) with Welch's t interval (unequal variances; Welch-Satterthwaite df).
    NaN when either side has fewer than 2 values; a zero-width interval when both have no spread."""
    na, ma, sa = _mean_sd(a)
    nb, mb, sb = _mean_sd(b)
    if na < 2 or nb < 2:
        return Difference(ma - mb if na and nb else math.nan, math.nan, math.nan, math.nan)
    va, vb = sa * sa / na, sb * sb / nb
    if va + vb == 0.0:
        return Difference(ma - mb, ma - mb, ma - mb, math.inf)
    df = (va + vb) ** 2 / (va * va / (na - 1) + vb * vb / (nb - 1))
    half = t_quantile(0.5 + 0.5 * level, df) * math.sqrt(va + vb)
    return Difference(ma - mb, ma - mb - half, ma - mb + half, df)


def welch_half_width(sd: float, n: int, level: float = LEVEL) -> float:
    """Half-width of welch_difference's interval for two samples of n values with the same sd (the
    Welch-Satterthwaite df is then 2n - 2)."""
    return t_quantile(0.5 + 0.5 * level, 2 * n - 2) * sd * math.sqrt(2.0 / n)
