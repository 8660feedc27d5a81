"""The paper's observables as targets: one function each, measured on a run's analysis, with its
distance to the paper and one score for a mixer (issue 27).

Each target is what Sinnott & Cleary (2003) report, with the line it comes from, and a tolerance
that says how close counts as agreeing. The distance of a target is (measured - paper) / tolerance,
so |d| <= 1 agrees. A mixer's score is the root mean square of the distances of the targets that
were measured, each capped at MISSED (a target that far off is missed, and one noisy measure, such
as a fully mixed blade's CoV oscillation, cannot outweigh the rest), each target weighted alike
(the four Table 1 cells are four of the ten targets).

`python -m mixerlab.report.score BLADE.h5 [DISC.h5]` prints them for runs.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mixerlab.analysis.kinematics import turning_rate
from mixerlab.analysis.signals import Peak, dominant_frequency, ripple, spectral_peaks

MISSED = 3.0                       # a distance past this counts as this much in the score
OSCILLATION_REV = 6.0              # the CoV's oscillation is read over the first 6 rev after the recolour
FALSE_ALARM = 0.01                 # a line counts as the run's oscillation if white noise stands as high this rarely
CENTROID_PLATEAU_REV = (5.0, 8.0)  # Fig. 9b: "stationary for three revs" after "about five revolutions"
CORE_BINS_R = (0.1, 0.5)           # Fig. 4: rigid "out to approximately half the mixer radius"; the centre is sparse
RATE_SMOOTHING_REV = 0.5           # the mixing rate's running mean, in revolutions, where no oscillation was found
RATE_TOP = 0.8                     # the mixing rate's top: where it is within 80 % of its maximum


def smoothed_rate(analysis, colouring: str = "quadrants") -> tuple[np.ndarray, np.ndarray] | None:
    """(revolutions after the recolour, the mixing rate d % mixed / d rev after a running mean over one
    period of the run's oscillation): oscillation_ratio, the blade's passage, which it removes;
    RATE_SMOOTHING_REV where none stands above noise. None where the record is too short."""
    rev = np.asarray(analysis.revolutions)
    rate = np.asarray(analysis.series[colouring].rate_per_revolution, float)
    step = float(np.median(np.diff(rev))) if len(rev) > 1 else math.nan
    if not math.isfinite(step) or step <= 0:
        return None
    ratio = oscillation_ratio(analysis)
    period = 1.0 / ratio if math.isfinite(ratio) and ratio > 0 else RATE_SMOOTHING_REV
    width = max(1, int(round(period / step)))
    return rev, np.convolve(np.nan_to_num(rate), np.ones(width) / width, mode="same")


def rate_peak_revolution(analysis, colouring: str = "quadrants") -> float:
    """Revolutions after the recolour at which the smoothed mixing rate (smoothed_rate) is largest. A
    running mean of width w moves the peak of a rise steeper than its fall toward the fall, by at most
    w/2 (0.2 rev for Fig. 8's shape at 1.5 oscillations a revolution)."""
    smoothed = smoothed_rate(analysis, colouring)
    return math.nan if smoothed is None else float(smoothed[0][int(np.argmax(smoothed[1]))])


def rate_top(analysis, colouring: str = "quadrants") -> tuple[float, float]:
    """The first and the last revolution at which the smoothed mixing rate is at least RATE_TOP of its
    maximum. The paper's rises "up until about two or three revolutions" and then falls (Fig. 8), so
    both lie near 2-3 rev there; a rate that rises fast to a flat top, and falls where the paper's
    does, starts early and ends at 2-3 rev."""
    smoothed = smoothed_rate(analysis, colouring)
    if smoothed is None:
        return math.nan, math.nan
    rev, rate = smoothed
    top = np.flatnonzero(rate >= RATE_TOP * rate.max())
    return float(rev[top[0]]), float(rev[top[-1]])


def centroid_plateau(analysis) -> float:
    """The quadrants' mean centroid radius over revolutions 5-8 after the recolour, as a fraction of R."""
    rev = analysis.revolutions
    inside = (rev >= CENTROID_PLATEAU_REV[0]) & (rev <= CENTROID_PLATEAU_REV[1])
    if not inside.any():
        return math.nan
    mean_d = np.nanmean(analysis.centroid_radius_d[inside], axis=1)
    return float(np.mean(mean_d) * analysis.diameter_m / analysis.shell_radius_m)


def line(analysis, y, until_rev: float = math.inf, from_rev: float = 0.0) -> Peak | None:
    """The dominant oscillation (analysis.signals.Peak) of y, a value a frame from the recolour on (or
    k values a frame, (frames, k): their powers averaged), from from_rev up to until_rev revolutions: y
    less its running mean over one revolution (which keeps the blade's passage), peaks under half the
    rotation rate ignored. None where the record is too short."""
    ripples = _ripples(analysis, y, until_rev, from_rev)
    return None if ripples is None else dominant_frequency(*ripples, fmin=0.5 * _rotation_hz(analysis))


def _rotation_hz(analysis) -> float:
    return abs(analysis.rpm) / 60.0


def _ripples(analysis, y, until_rev: float = math.inf, from_rev: float = 0.0
             ) -> tuple[np.ndarray, np.ndarray] | None:
    """(t [s], each series less its running mean over one revolution) for line; None where the record
    is too short. A series with a gap (a quadrant without a centroid) is left out."""
    f_imp = _rotation_hz(analysis)
    rev = np.asarray(analysis.revolutions)
    keep = (rev >= from_rev) & (rev <= until_rev)
    if f_imp == 0 or keep.sum() < 16:
        return None
    columns = np.asarray(y, dtype=float)[keep].reshape(int(keep.sum()), -1).T
    columns = columns[np.isfinite(columns).all(axis=1)]
    if len(columns) == 0:
        return None
    t = np.asarray(analysis.t)[keep]
    residuals = [ripple(t, column, 1.0 / f_imp) for column in columns]
    t = residuals[0][0]
    return (t, np.array([r for _, r in residuals])) if len(t) >= 16 else None


def next_line(analysis) -> tuple[float, float]:
    """The quadrant curves' second spectral peak (analysis.signals.spectral_peaks, over the same
    ripples as oscillation_ratio's): (its frequency over the rotation rate, its power over the
    highest's); NaNs where the record is too short."""
    ripples = _ripples(analysis, analysis.centroid_radius_d)
    if ripples is None:
        return math.nan, math.nan
    f_imp = _rotation_hz(analysis)
    peaks = spectral_peaks(*ripples, fmin=0.5 * f_imp)
    return (peaks[1][0] / f_imp, peaks[1][1]) if len(peaks) > 1 else (math.nan, math.nan)


def lines_by_third(analysis) -> list[tuple[float, float]]:
    """The oscillation third by third: for each third of the run stage (in revolutions), (the
    quadrants' centroid line over the rotation rate, NaN unless it stands above
    white noise; the quadrant centroids' omega over the impeller's over that span). A blade of two arms
    passes a colour mass 2 (1 - its omega) times a revolution, and the colour masses turn at different
    rates as they mix (on the mid runs slowest over the middle third), so the line drifts over the run
    and a spectrum of the whole run stage can show it as two (docs/GEOMETRY.md, "What the two lines
    are"). A third of 13.3 rev, less the running mean's revolution, is 3.4 rev: its spectrum's bins
    are 0.29 of the rotation rate apart, and dominant_frequency's parabola places the peak between them."""
    rev, f_imp = np.asarray(analysis.revolutions), _rotation_hz(analysis)
    edges = np.linspace(0.0, float(rev[-1]), 4)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        ratio = _counted_ratio(analysis, line(analysis, analysis.centroid_radius_d, hi, lo))
        inside = (rev >= lo) & (rev <= hi)
        turning = math.nan
        if analysis.centroid_angle is not None and f_imp:
            turning = turning_rate(np.asarray(analysis.t)[inside], analysis.centroid_angle[inside]) / (2 * math.pi * f_imp)
        out.append((ratio, turning))
    return out


def _centroid_line(analysis) -> Peak | None:
    return line(analysis, analysis.centroid_radius_d)


def oscillation_ratio(analysis) -> float:
    """The run's oscillation over the impeller's rotation rate (paper: 2.5 Hz at 100 rpm, 1.5), read on
    the four quadrants' centroid radii over the whole run stage, their powers averaged: Figure 9 plots
    "the radial centroid positions for each particle quadrant" (line 167), and "the sinusoidal
    oscillation visible in the centroid curves has the same frequency as that already seen in figure
    7(c)" (line 163). Not on their mean: the blade's two arms meet opposite quadrants together and
    neighbouring ones half a passage apart, so the mean cancels most of the line (on the mid runs its
    amplitude is 6-28 % of each quadrant's; docs/GEOMETRY.md, "The blade's oscillation"). NaN
    unless the line stands above white noise (false alarm under FALSE_ALARM)."""
    return _counted_ratio(analysis, _centroid_line(analysis))


def _counted_ratio(analysis, peak: Peak | None) -> float:
    """A line's frequency over the rotation rate, NaN unless it stands above white noise (false alarm
    under FALSE_ALARM)."""
    if peak is None or peak.false_alarm >= FALSE_ALARM:
        return math.nan
    return peak.hz / _rotation_hz(analysis)


def oscillation_false_alarm(analysis) -> float:
    """The false alarm of oscillation_ratio's line (NaN where the record is too short)."""
    peak = _centroid_line(analysis)
    return peak.false_alarm if peak else math.nan


def quadrant_false_alarm(analysis) -> float:
    """The largest of the four quadrants' false alarms, each curve's line read alone (NaN where the
    record is too short). oscillation_false_alarm judges the pooled spectrum against independent
    white-noise series; the quadrants' curves are not independent (their increments correlate), so
    this says whether each line stands above noise without that assumption."""
    columns = np.asarray(analysis.centroid_radius_d, dtype=float).reshape(len(analysis.t), -1).T
    peaks = [line(analysis, column) for column in columns]  # a curve with a gap gives None
    return max((p.false_alarm for p in peaks if p is not None), default=math.nan)


def cov_oscillation(analysis) -> tuple[float, float]:
    """The quadrant CoV's dominant oscillation over the rotation rate and its false alarm, over the first
    OSCILLATION_REV revolutions, while the bed is still mixing: the paper sees it "superimposed on the
    mixing measures" (line 151), and once a bed is mixed the CoV's spectrum is noise."""
    peak = line(analysis, analysis.series["quadrants"].cov, OSCILLATION_REV)
    return (peak.hz / _rotation_hz(analysis), peak.false_alarm) if peak else (math.nan, math.nan)


def _core(analysis) -> tuple[np.ndarray, np.ndarray]:
    r, omega = np.asarray(analysis.omega_r), np.asarray(analysis.omega) / analysis.knight_omega
    keep = np.isfinite(omega)
    return r[keep], omega[keep]


def core_omega_ratio(analysis) -> float:
    """The core's mean omega over Knight's omega_D, between 0.1 R and 0.5 R."""
    r, w = _core(analysis)
    inside = (r >= CORE_BINS_R[0]) & (r <= CORE_BINS_R[1])
    return float(np.mean(w[inside])) if inside.any() else math.nan


def core_extent(analysis, within: float = 0.1) -> float:
    """How far out, as r / R, omega stays within `within` of omega_D, from 0.1 R outwards: the centre
    of the first bin past 0.1 R that leaves that band (1 if none does)."""
    r, w = _core(analysis)
    outer = r >= CORE_BINS_R[0]
    off = np.flatnonzero(np.abs(w[outer] - 1.0) > within)
    return float(r[outer][off[0]]) if len(off) else 1.0


@dataclass(frozen=True)
class Target:
    """One observable of the paper: what, for which impeller, the paper's value, the tolerance that
    counts as agreeing (same units), where the paper says it, how it is measured, and the key that
    holds it in a geometry study's record (report/geometry.py)."""

    name: str
    impeller: str
    paper: float
    tolerance: float
    source: str
    measure: Callable[[object], float]
    key: str


def _table_1(colouring: str) -> Callable[[object], float]:
    return lambda analysis: analysis.percent_mixed_at(colouring)


TARGETS = (
    Target("blade quadrants, % mixed at 13 rev", "blade", 87.0, 5.0, "Table 1", _table_1("quadrants"), "quadrants_13"),
    Target("blade annuli, % mixed at 13 rev", "blade", 75.0, 5.0, "Table 1", _table_1("annuli"), "annuli_13"),
    Target("disc quadrants, % mixed at 13 rev", "disc", 65.0, 5.0, "Table 1", _table_1("quadrants"), "quadrants_13"),
    Target("disc annuli, % mixed at 13 rev", "disc", 7.0, 5.0, "Table 1", _table_1("annuli"), "annuli_13"),
    Target("blade oscillation / rotation rate", "blade", 1.5, 0.15,
           "p. 151: 2.5 Hz, 'between 1 and 2 times the blade rotation rate'; p. 163: the centroid curves' "
           "(each quadrant's, Fig. 9) has 'the same frequency'", oscillation_ratio, "oscillation_centroid_ratio"),
    Target("blade quadrant mixing rate peak [rev]", "blade", 2.5, 0.5,
           "Fig. 8: 'a linear increase ... until about two or three revolutions'", rate_peak_revolution,
           "rate_peak_rev"),
    Target("disc quadrant mixing rate peak [rev]", "disc", 2.5, 0.5, "Fig. 8 (both curves)", rate_peak_revolution,
           "rate_peak_rev"),
    Target("blade centroid plateau, rev 5-8 [R]", "blade", 0.10, 0.03,
           "Fig. 9b: 'stationary for three revs at about 10% of the mixer radius'", centroid_plateau,
           "centroid_plateau_R"),
    Target("disc core omega / omega_D, 0.1-0.5 R", "disc", 1.0, 0.1,
           "Fig. 4: 'a rigid body with an angular velocity of omega_D'", core_omega_ratio, "core_omega_ratio"),
    Target("disc rigid core extent [R]", "disc", 0.5, 0.1, "Fig. 4: 'out to approximately half the mixer radius'",
           core_extent, "core_extent_R"),
)


def _row(target: Target, value: float) -> dict:
    return {"target": target.name, "impeller": target.impeller, "value": value, "paper": target.paper,
            "tolerance": target.tolerance, "distance": (value - target.paper) / target.tolerance,
            "source": target.source}


def measure_targets(analyses: dict) -> list[dict]:
    """The targets measured on analyses (impeller -> RunAnalysis): a row each with the value, the
    paper's and the distance (NaN where that impeller's run is missing)."""
    return [_row(t, float(t.measure(analyses[t.impeller])) if t.impeller in analyses else math.nan)
            for t in TARGETS]


def record_rows(record: dict, impeller: str) -> list[dict]:
    """The rows of impeller's targets from a geometry study's record (a key each; NaN where it lacks one)."""
    value = lambda key: math.nan if record.get(key) is None else float(record[key])  # noqa: E731
    return [_row(t, value(t.key)) for t in TARGETS if t.impeller == impeller]


def score(rows: list[dict]) -> float:
    """Root mean square of the measured targets' distances, each capped at MISSED (each target
    weighted alike; 1 = on average one tolerance from the paper)."""
    d = [min(abs(r["distance"]), MISSED) for r in rows if math.isfinite(r["distance"])]
    return math.sqrt(sum(x * x for x in d) / len(d)) if d else math.nan


def run_targets(analysis) -> dict:
    """The targets of one run's impeller: target name -> measured value (for the run's summary)."""
    return {t.name: float(t.measure(analysis)) for t in TARGETS if t.impeller == analysis.impeller}
