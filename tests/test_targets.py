"""The paper's observables as targets (report/targets.py), measured on analyses whose answers are known."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from mixerlab.report import targets


def analysis(impeller="blade", **over):
    """A run's analysis with a known answer for every target: 20 frames a revolution for 13 rev at 100 rpm."""
    rev = np.arange(0, 13.0001, 0.05)
    rate = np.interp(rev, [0, 2.5, 13], [0, 40, 0])  # a linear rise to 2.5 rev, then a fall (Fig. 8's shape)
    rate = rate + 5 * np.sin(2 * np.pi * 1.5 * rev)  # and the blade's passage on top of it
    R, d = 0.07, 0.0042
    t = rev * 60.0 / 100.0
    fall = np.where(rev < 3, 0.4, np.where(rev < 5, 0.2 * (1 + np.cos(np.pi * (rev - 3) / 2)), 0.0))
    # each quadrant's centroid: 0.1 R from rev 5 on, a 2.5 Hz line, in step in opposite quadrants and half a
    # period apart in neighbouring ones (so their mean holds none of it), and noise of its own
    phase = np.pi * np.arange(4)
    ripple = 0.5 * np.sin(2 * np.pi * 2.5 * t[:, None] + phase) + 0.1 * np.random.default_rng(0).standard_normal((rev.size, 4))
    centroid = ((0.1 + fall) * R / d)[:, None] + ripple
    r = np.arange(0.025, 1.0, 0.05)
    omega_d = 10.44
    omega = np.where(r < 0.52, omega_d, 0.5 * omega_d)  # rigid out to the 0.475 bin, slow past it
    omega[0] = np.nan  # the sparse centre
    cov = 1.0 + 0.9 * np.exp(-0.5 * rev) + 0.01 * np.sin(2 * np.pi * 2.5 * t)  # 2.5 Hz while mixing
    cov = cov + np.where(rev > 6, 0.05 * np.sin(2 * np.pi * 9.0 * t), 0.0)   # and a larger 9 Hz once mixed
    series = {c: SimpleNamespace(rate_per_revolution=rate, cov=cov) for c in ("quadrants", "annuli")}
    base = dict(impeller=impeller, revolutions=rev, t=t, series=series, centroid_radius_d=centroid, diameter_m=d,
                shell_radius_m=R, rpm=100.0, oscillation={"quadrant_cov": (2.5, 0.01)}, omega_r=r, omega=omega,
                knight_omega=omega_d, percent_mixed_at=lambda c: {"quadrants": 90.0, "annuli": 70.0}[c],
                blade_surface=None, bulk_omega_ratio=0.25, centroid_omega_ratio=0.2, centroid_angle=None)
    if impeller == "blade":  # a surface 20 mm high with a heap 8 mm higher over the 30 deg ahead of each arm
        angle = np.arange(-87.5, 90.0, 5.0)
        base["blade_surface"] = (angle, 0.020 + 0.008 * ((angle > 0) & (angle < 30)))
    return SimpleNamespace(**{**base, **over})


def test_each_target_measures_its_observable():
    a = analysis()
    # the running mean over the ripple's period (2/3 rev) moves the peak of this 16/rev rise and 3.8/rev fall
    # by (0.5 - 3.8/19.8) x 2/3 = 0.21 rev toward the fall; the ripple itself moves it no further
    assert targets.rate_peak_revolution(a) == pytest.approx(2.5 + 0.21, abs=0.06)
    # the ripple's 4.5 cycles over the plateau's 3 rev leave up to 0.03 R / (4.5 pi) = 0.002 R, its noise 0.0008 R
    assert targets.centroid_plateau(a) == pytest.approx(0.10, abs=0.003)
    assert targets.oscillation_ratio(a) == pytest.approx(1.5, rel=0.02)  # the centroid's 2.5 Hz line
    assert targets.oscillation_false_alarm(a) < targets.FALSE_ALARM
    ratio, false_alarm = targets.cov_oscillation(a)
    assert ratio == pytest.approx(1.5, rel=0.02) and false_alarm < 0.01  # the CoV's 9 Hz after 6 rev is not read
    assert targets.core_omega_ratio(a) == pytest.approx(1.0)
    assert targets.core_extent(a) == pytest.approx(0.525)  # the first bin that leaves omega_D's 10 % band


def test_the_core_extent_follows_where_the_core_stops_turning_rigidly():
    a = analysis()
    a.omega = np.where(a.omega_r < 0.3, a.knight_omega, 0.2 * a.knight_omega)
    assert targets.core_extent(a) == pytest.approx(0.325)
    assert targets.core_omega_ratio(a) < 0.8


def test_distances_and_the_score():
    rows = targets.measure_targets({"blade": analysis("blade")})
    by = {r["target"]: r for r in rows}
    assert by["blade quadrants, % mixed at 13 rev"]["distance"] == pytest.approx((90 - 87) / 5)
    assert by["blade annuli, % mixed at 13 rev"]["distance"] == pytest.approx((70 - 75) / 5)
    assert math.isnan(by["disc quadrants, % mixed at 13 rev"]["value"])  # no disc run given
    measured = [r["distance"] for r in rows if math.isfinite(r["distance"])]
    assert len(measured) == 5
    assert targets.score(rows) == pytest.approx(math.sqrt(np.mean(np.square(measured))))
    rows[4]["distance"] = 26.0  # a noisy oscillation far off counts as missed, no more
    capped = [min(abs(r["distance"]), targets.MISSED) for r in rows if math.isfinite(r["distance"])]
    assert targets.score(rows) == pytest.approx(math.sqrt(np.mean(np.square(capped))))
    assert targets.run_targets(analysis("disc")).keys() == {t.name for t in targets.TARGETS if t.impeller == "disc"}


def test_the_oscillation_is_read_on_each_quadrants_centroid_not_on_their_mean():
    """Figure 9 plots each quadrant's centroid radius. The fixture's quadrants carry the 2.5 Hz line in
    antiphase pairs, as the blade's two arms drive them, so their mean carries none of it: the target
    still finds 1.5, while the mean's highest peak is noise."""
    a = analysis()
    assert targets.oscillation_ratio(a) == pytest.approx(1.5, rel=0.02)
    mean = targets.line(a, np.mean(a.centroid_radius_d, axis=1))
    assert mean.false_alarm > targets.FALSE_ALARM or abs(mean.hz - 2.5) > 0.1
    assert mean.amplitude < 0.1 * targets.line(a, a.centroid_radius_d).amplitude


def test_the_next_line_of_the_quadrants_curves_and_its_power():
    """The fixture's quadrants carry one line (2.5 Hz) in noise: the next peak is weak. With a second
    line of 0.3 beside its 0.5, at 3.0 Hz, in the same antiphase pairs: 1.8 times the rotation rate.
    Less their running mean over one revolution (0.6 s), a line of f keeps 1 - sinc(0.6 f) of itself:
    1.212 at 2.5 Hz, 1.104 at 3.0 Hz, so the second has (0.3 x 1.104 / (0.5 x 1.212))^2 = 0.299 of the
    first's power (the noise moves it by a few %)."""
    a = analysis()
    assert targets.next_line(a)[1] < 0.1
    phase = np.pi * np.arange(4)
    a.centroid_radius_d = a.centroid_radius_d + 0.3 * np.sin(2 * np.pi * 3.0 * a.t[:, None] + phase)
    ratio, power = targets.next_line(a)
    assert ratio == pytest.approx(1.8, abs=0.02) and power == pytest.approx(0.299, rel=0.1)
    assert targets.oscillation_ratio(a) == pytest.approx(1.5, rel=0.02)  # the stronger line still leads


def test_a_centroid_without_a_line_has_no_oscillation():
    """Noise alone on the centroid is no oscillation of the paper's: the target is left unmeasured, and
    the mixing rate is smoothed over RATE_SMOOTHING_REV in its place."""
    a = analysis()
    a.centroid_radius_d = 2.0 + np.random.default_rng(1).standard_normal((a.revolutions.size, 4))
    assert targets.oscillation_false_alarm(a) > 0.05
    assert math.isnan(targets.oscillation_ratio(a))
    assert math.isnan(targets.measure_targets({"blade": a})[4]["distance"])


def test_a_records_score_is_the_score_of_its_runs_targets():
    """A geometry study's record holds each target under its key: scored from the record, a run scores
    as its analysis does, and a key the record lacks leaves that target out."""
    a = analysis()
    rows = targets.measure_targets({"blade": a})
    record = {t.key: t.measure(a) for t in targets.TARGETS if t.impeller == "blade"}
    assert targets.score(targets.record_rows(record, "blade")) == pytest.approx(targets.score(rows))
    del record["oscillation_centroid_ratio"]
    kept = [r for r in rows if r["target"] != "blade oscillation / rotation rate"]
    assert targets.score(targets.record_rows(record, "blade")) == pytest.approx(targets.score(kept))


def test_the_rates_top_runs_from_its_rise_to_its_fall():
    """A rate that rises to its maximum in 1 rev, stays there to 2.8 rev and then falls as exp(-x / 4 rev)
    (no oscillation: smoothed over RATE_SMOOTHING_REV) is within 80 % of its maximum from 0.8 rev to
    2.8 + 4 ln(1.25) = 3.69 rev. The rise is a straight ramp, which a running mean leaves in place:
    the start is off by the frames' 0.05 rev and the even-width mean's one frame off centre. The fall
    is curved, and a running mean moves a crossing there by under half its width (0.25 rev)."""
    a = analysis()
    rev = a.revolutions
    rate = np.where(rev < 1, rev, np.where(rev < 2.8, 1.0, np.exp(-(rev - 2.8) / 4)))
    a.series = {c: SimpleNamespace(rate_per_revolution=20 * rate, cov=a.series[c].cov) for c in a.series}
    a.centroid_radius_d = np.full_like(a.centroid_radius_d, 2.0)  # no line: the rate's running mean is 0.5 rev
    start, end = targets.rate_top(a)
    assert start == pytest.approx(0.8, abs=0.1)
    assert end == pytest.approx(2.8 + 4 * np.log(1.25), abs=0.25)


def test_the_line_is_read_third_by_third_where_the_colour_masses_turn_at_different_rates():
    """The quadrant centroids turn at 0.125, 0.05 and 0.175 of the blade over the thirds of the run
    stage, and each carries the two-armed blade's passage of it, 2 (1 - that) = 1.75, 1.90 and 1.65
    times the rotation rate, in antiphase pairs, with noise. Each third reads its own line (its bins
    are 0.29 apart; the parabola places it within 0.03) and its own turning rate. The spectrum of the
    whole run stage reads a blend of them (1.85 here) with a second line beside it (0.14 of its power;
    the fixture's one steady line leaves 0.002), as the 6.5 and 7.5 mm blades' spectra do."""
    a = analysis()
    rev, f = a.revolutions, 100.0 / 60.0
    third = np.minimum((3 * rev / rev[-1]).astype(int), 2)
    turning = np.array([0.125, 0.05, 0.175])[third]
    ratio = 2 * (1 - turning)
    phase = 2 * np.pi * np.concatenate([[0.0], np.cumsum(ratio[1:] * np.diff(rev))])  # continuous through each change
    noise = 0.1 * np.random.default_rng(2).standard_normal((rev.size, 4))
    a.centroid_radius_d = 20.0 + 0.5 * np.sin(phase[:, None] + np.pi * np.arange(4)) + noise
    angle = 2 * np.pi * np.concatenate([[0.0], np.cumsum(turning[1:] * np.diff(rev))])
    a.centroid_angle = angle[:, None] + 0.5 * np.pi * np.arange(4)
    thirds = targets.lines_by_third(a)
    assert [r for r, _ in thirds] == pytest.approx([1.75, 1.90, 1.65], abs=0.03)
    assert [w for _, w in thirds] == pytest.approx([0.125, 0.05, 0.175], abs=0.005)
    assert 1.65 < targets.oscillation_ratio(a) < 1.90 and targets.next_line(a)[1] > 0.05
    a.centroid_angle = None
    assert all(math.isnan(w) for _, w in targets.lines_by_third(a))


def test_each_quadrants_line_is_judged_alone_as_well():
    """The fixture's four curves each carry the line well above their noise (0.5 against 0.1), so each
    alone stands above white noise; with one curve's line gone, that curve's false alarm is the
    largest, and it is what noise alone gives."""
    a = analysis()
    assert targets.quadrant_false_alarm(a) < targets.FALSE_ALARM
    a.centroid_radius_d[:, 2] = 20.0 + np.random.default_rng(3).standard_normal(a.revolutions.size)
    assert targets.quadrant_false_alarm(a) > 0.05
    assert targets.oscillation_false_alarm(a) < targets.FALSE_ALARM  # the three other curves carry the pooled line
