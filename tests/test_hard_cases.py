"""The hard-case suite (presets/hard/): each case runs stably or stops early with the right diagnosis.

Expected outcomes were found by running the cases (benchmarks/stability.py; docs/STABILITY.md) and
are asserted here with the reason, so a change in behaviour shows up as a failure. "stable" means no
guard tripped: no NaN, no escaped particle, every overlap under 10 % of d, the energy budget kept.
"""
import pytest

from mixerlab.studies.stability import run_named

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)


def _assert_stable(r):
    assert r.outcome == "stable", r.message
    assert r.escaped == 0
    assert r.max_overlap < 0.10
    assert r.max_kinetic_energy < r.impeller_work + 1e-3  # bounded: never more than the work put in plus the fall


@pytest.mark.parametrize("name", ["blade-zero-floor-clearance", "blade-floor-gap-half-d",
                                  "blade-wall-clearance-half-d", "dt-at-limit", "polydisperse-1-3"])
def test_stable_cases(name):
    _assert_stable(run_named(name))


def test_rpm_jump_0_500_0_is_stable_and_comes_to_rest():
    r = run_named("rpm-jump")
    _assert_stable(r)
    assert r.final_kinetic_energy < 0.2 * r.max_kinetic_energy  # the bed slows down once the blade stops


def test_1000_rpm_stops_on_the_overlap_guard():
    """At 1.7 m/s tip speed a k = 1000 N/m contact between 3 mm spheres overlaps
    v sqrt(m/k) / d ~ 11 % of d: the springs are too soft, and the run says so."""
    r = run_named("rpm-1000")
    assert r.outcome == "stopped"
    assert r.message.startswith("overlap guard:") and "stiffer k_n" in r.message
    assert r.escaped == 0


@pytest.mark.parametrize("name,key", [("dt-above-limit", "numerics.dt_fraction"),
                                      ("overlapping-fill", "particles.fill_spacing")])
def test_refused_cases(name, key):
    r = run_named(name)
    assert r.outcome == "refused" and f"'{key}'" in r.message and r.steps == 0


def test_dt_refusal_names_tc_and_dt():
    """t_c of the lightest pair: two 2.9 mm spheres (2500 kg/m^3, k_n = 2000 N/m, e = 0.9)."""
    import math

    from mixerlab.settings.contact import collision_time

    m = 2500 * math.pi / 6 * 0.0029**3
    t_c = collision_time(2000.0, 0.9, m / 2)
    r = run_named("dt-above-limit")
    assert f"t_c = {t_c:.4g} s" in r.message and f"dt = {0.13 * t_c:.4g} s" in r.message


def test_levitation_paper_parameters_and_e1():
    """Kuo et al. (2002) saw particles levitate; the paper did not. After 5 revolutions, under 1 % of
    the particles are more than 5 d above the settled bed, at e = 0.9 and at e = 1 with friction
    (measured 0.00 % at both, docs/STABILITY.md: this model does not levitate either)."""
    paper = run_named("paper-e09-levitation")
    elastic = run_named("elastic-e1-friction")
    _assert_stable(paper)
    _assert_stable(elastic)
    assert paper.levitating < 0.01
    assert elastic.levitating < 0.01


def test_long_run_20_revolutions():
    r = run_named("long-run")
    _assert_stable(r)
    assert r.simulated_s > 6.4  # 20 revolutions at 187 rpm after the settle
