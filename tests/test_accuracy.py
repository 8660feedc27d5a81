"""mixerlab bench accuracy --quick: two factors x 2 seeds x both impellers on one local Dask cluster; the
report's numbers are the sweeps' own point rows; a setting that changes nothing is never "outside"; a
second call reruns nothing; the verdict against +-2 points."""
import contextlib
import io
import json
import math

import pytest

import mixerlab.studies.sweep
from mixerlab.analysis.stats import welch_difference, welch_half_width
from mixerlab.report.measures import PAPER_IMPELLERS
from mixerlab.studies.accuracy import FACTORS, MIXED, cell, overall, verdict
from mixerlab.cli import main

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)

# the energy guard never trips in these runs and a guard does not change a trajectory: the same runs twice
NULL = '''base = "accuracy"
seeds = 5
combine = "zip"
reference = { "guards.energy_tolerance" = 0.05 }
[axes]
"guards.energy_tolerance" = [0.5, 0.05]
'''


def _no_cluster(*_):
    raise AssertionError("a Dask cluster was started")


@pytest.fixture(scope="module")
def study(tmp_path_factory, drawn_in_module):
    """`bench accuracy --quick` with the shipped damping-n factor and the null factor; (root, argv, stdout)."""
    root = tmp_path_factory.mktemp("accuracy")
    (root / "accuracy-null.toml").write_text(NULL)
    argv = ["bench", "accuracy", "--quick", "--seeds", "2", "--workers", "2", "--factors", "damping-n",
            str(root / "accuracy-null.toml"), "--out", str(root / "report"), "--runs", str(root / "runs")]
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(argv)
    assert code == 0, stderr.getvalue()[-2000:]
    return root, argv, stdout.getvalue()


def _points(root, factor, impeller):
    return json.loads((root / "runs" / f"{factor}-{impeller}" / "points.json").read_text())


def test_report_table_and_plot_come_from_the_sweeps_points(study):
    root, _, stdout = study
    report = (root / "report" / "accuracy.md").read_text()
    assert "`mixerlab bench accuracy --quick --factors damping-n" in report and "UTC" in report
    assert "16 jobs (16 run now, 0 finished before): 16 ok, 0 guard stops, 0 failed" in report
    assert "## Settings within 2 points of the reference at 95 % confidence" in report
    assert (root / "report" / "pareto.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    combined = json.loads((root / "report" / "points.json").read_text())
    for factor in ("damping-n", "null"):
        for impeller in PAPER_IMPELLERS:
            rows = _points(root, factor, impeller)
            assert [{k: v for k, v in r.items() if k not in ("factor", "impeller")} for r in combined
                    if (r["factor"], r["impeller"]) == (factor, impeller)] == rows
            results = json.loads((root / "runs" / f"{factor}-{impeller}" / "results.json").read_text())
            assert len(results) == 4 and all(r["outcome"] == "ok" and r["impeller"] == impeller for r in results)
            assert {r["seed"] for r in results} == {1, 2}
    clamped = {r["measure"]: r for r in _points(root, "damping-n", "disc")
               if r["material.particle_particle.damping"] == "clamped"}
    row = next(line for line in report.splitlines() if line.startswith("| damping-n | damping = clamped"))
    assert cell(clamped["final_percent_mixed.annuli"]) in row  # the number printed is the sweep's
    assert cell(clamped["settled_bed_depth_m"], 1e3, "{:.2f}") in report
    assert "| factor | setting |" in stdout and "wrote" in stdout


STATS = {"measure", "n", "guard_stops", "failed", "mean", "sd", "ci95_low", "ci95_high", "reference", "diff",
         "diff_ci95_low", "diff_ci95_high", "counts"}


def test_the_pareto_plot_draws_each_setting_at_its_wall_time_and_difference(study, drawn_in_module):
    """A panel per impeller and colouring: every setting's marker at (mean wall time of its jobs,
    |% mixed - reference|) of the sweeps' point rows, its reference at 0, the 2-point line dashed."""
    root, _, _ = study
    fig = drawn_in_module["pareto.png"]
    assert len(fig.axes) == len(MIXED)
    for ax, (impeller, colouring) in zip(fig.axes, MIXED):
        assert ax.get_title() == f"{impeller} by {colouring}"
        want = []
        for factor in ("damping-n", "null"):
            rows = _points(root, factor, impeller)
            at = lambda r: tuple((k, v) for k, v in r.items() if k not in STATS)  # noqa: E731 (the point)
            wall = {at(r): r["mean"] for r in rows if r["measure"] == "wall_s"}
            for r in rows:
                if r["measure"] == f"final_percent_mixed.{colouring}":
                    want.append((wall[at(r)], 0.0 if r["reference"] else abs(r["diff"])))
        got = [tuple(c.lines[0].get_xydata()[0]) for c in ax.containers]
        assert sorted(got) == sorted(want) and len(want) == 4
        dashed = [line for line in ax.lines if line.get_linestyle() == "--"]
        assert len(dashed) == 1 and list(dashed[0].get_ydata()) == [2.0, 2.0]


def test_the_resolution_table_pools_the_seed_spread_of_every_point(study):
    """The pooled sd is sqrt(sum (n-1) sd^2 / sum (n-1)) over both factors' points; the half-width is
    Welch's with equal n and sd: t(0.975, 2n - 2) sd sqrt(2/n) (t(0.975, 8) = 2.306 for 5 seeds)."""
    root, _, _ = study
    report = (root / "report" / "accuracy.md").read_text()
    rows = [r for factor in ("damping-n", "null") for r in _points(root, factor, "blade")
            if r["measure"] == "final_percent_mixed.quadrants"]
    assert len(rows) == 4 and all(r["n"] == 2 for r in rows)
    sd = math.sqrt(sum(r["sd"] ** 2 for r in rows) / 4)
    assert f"| blade quadrants | {sd:.2f} | 4, 2 | {welch_half_width(sd, 2):.2f} |" in report
    assert welch_half_width(1.0, 5) == pytest.approx(2.306004 * math.sqrt(0.4), rel=1e-6)
    assert welch_half_width(1.0, 2) == pytest.approx(4.302653 * 1.0, rel=1e-6)
    d = welch_difference([1.0, 2.0, 3.0], [4.0, 5.0, 6.0])  # sd 1 on both sides: the same half-width
    assert d.high - d.diff == pytest.approx(welch_half_width(1.0, 3), rel=1e-12)


def test_a_setting_that_changes_nothing_is_never_outside(study):
    root, _, _ = study
    unsure = []
    for impeller, colouring in MIXED:
        rows = {r["guards.energy_tolerance"]: r for r in _points(root, "null", impeller)
                if r["measure"] == f"final_percent_mixed.{colouring}"}
        same, reference = rows[0.5], rows[0.05]
        assert reference["reference"] and same["n"] == reference["n"] == 2
        assert same["mean"] == reference["mean"] and same["diff"] == 0.0  # the same runs, bit for bit
        # two identical samples: Welch's df is 2 and its interval 0 +- t(0.975, 2) sd, which decides the
        # verdict: within when that half-width is at most 2 points, else cannot tell (never outside)
        half = 0.95 * math.sqrt(2 / (1 - 0.95**2)) * same["sd"]  # t(0.975, 2) in closed form
        assert same["sd"] == reference["sd"] > 0 and not same["counts"]
        assert (same["diff_ci95_low"], same["diff_ci95_high"]) == (pytest.approx(-half), pytest.approx(half))
        expected = "within" if half <= 2.0 else "cannot tell"
        assert verdict(same) == expected
        if expected != "within":
            unsure.append(f"{impeller} {colouring}")
    report = (root / "report" / "accuracy.md").read_text()
    row = next(line for line in report.splitlines() if line.startswith("| null | energy_tolerance = 0.5 |"))
    assert row.endswith(f"| {'cannot tell: ' + ', '.join(unsure) if unsure else 'within'} |"), row


def test_second_call_reruns_nothing(study, monkeypatch, capsys):
    root, argv, _ = study
    before = (root / "report" / "accuracy.md").read_text()
    monkeypatch.setattr(mixerlab.studies.sweep, "_client", _no_cluster)
    assert main(argv) == 0
    assert "16 jobs (0 run now, 16 finished before): 16 ok" in capsys.readouterr().out
    after = (root / "report" / "accuracy.md").read_text()
    table = lambda text: text[text.index("| factor |"):]  # noqa: E731 (the header has the date)
    assert table(after) == table(before)


def _row(diff, low, high):
    return {"reference": False, "diff": diff, "diff_ci95_low": low, "diff_ci95_high": high}


def test_verdict_against_two_points():
    assert verdict(_row(0.5, -1.9, 1.9)) == "within"
    assert verdict(_row(3.0, 2.1, 3.9)) == verdict(_row(-3.0, -3.9, -2.1)) == "outside"
    assert verdict(_row(1.0, -0.5, 2.5)) == verdict(_row(0.0, -5.0, 5.0)) == "cannot tell"
    assert verdict(_row(math.nan, None, None)) == verdict(None) == "cannot tell"  # too few runs
    rows = {"a": _row(0.5, -1.0, 1.0), "b": _row(1.0, -0.5, 2.5), "c": _row(3.0, 2.5, 3.5)}
    assert overall(rows) == "outside: c"
    assert overall({k: rows[k] for k in "ab"}) == "cannot tell: b" and overall({"a": rows["a"]}) == "within"
    assert cell(_row(-1.25, -2.5, 0.04)) == "-1.2 [-2.5, +0.0]"
    assert cell({"reference": True, "mean": 52.26, "ci95_low": 50.0, "ci95_high": 54.5}) == "52.3 [50.0, 54.5]"


@pytest.mark.parametrize("argv, wanted", [
    (["--factors", "dt", "nonsense"], "--factors: 'nonsense' is not one of " + ", ".join(FACTORS)),
    (["--factors", "dt", "dt"], "two factors share the name 'dt'"),
    (["--seeds", "1"], "--seeds 1: at least 2"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers sizes the local cluster"),
])
def test_bad_options_are_one_line_exit_2_and_start_nothing(argv, wanted, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(mixerlab.studies.sweep, "_client", _no_cluster)
    assert main(["bench", "accuracy", *argv, "--out", str(tmp_path / "out"), "--runs", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and wanted in err[0], err
    assert not (tmp_path / "out").exists() and not (tmp_path / "runs").exists()
