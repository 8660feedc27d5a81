"""The geometry study's tables from results files (report/geometry.py render): points grouped by the
settings that differ from the reference, means with t intervals, Welch differences in bold only when
their interval excludes 0, and a tornado figure."""
from __future__ import annotations

import json

import numpy as np
import pytest

from mixerlab.analysis.stats import mean_interval, welch_difference
from mixerlab.report import geometry


def _record(height: float, seed: int, q6: float) -> dict:
    values = {key: 50.0 for key, _, _ in geometry.MEASURES}
    return {"settings": {"impeller.blade_height_m": height, "shell.radius_m": 0.07}, "seed": seed, **values,
            "quadrants_6": q6}


def test_render_groups_points_and_marks_only_differences_that_count(tmp_path):
    rng = np.random.default_rng(0)
    ref = [90 + rng.normal(0, 1) for _ in range(3)]
    low = [80 + rng.normal(0, 1) for _ in range(3)]     # 10 points below: counts
    same = [90.5 + rng.normal(0, 1) for _ in range(3)]  # within the scatter: does not
    records = ([_record(0.02, s, v) for s, v in enumerate(ref)] + [_record(0.01, s, v) for s, v in enumerate(low)]
               + [_record(0.015, s, v) for s, v in enumerate(same)])
    (tmp_path / "blade-fast.json").write_text(json.dumps({"sweep": "geometry-blade-fast", "records": records}))
    text = geometry.render(tmp_path).read_text()
    rows = {line.split(" | ")[0].lstrip("| "): line for line in text.splitlines() if line.startswith("| ")}
    assert set(rows) >= {"reference", "blade_height_m = 0.01", "blade_height_m = 0.015"}
    column = [label for _, label, _ in geometry.MEASURES].index("quadrants % mixed at 6 rev") + 2
    iv = mean_interval(ref)
    assert rows["reference"].split(" | ")[column] == f"{iv.mean:.3g} [{iv.low:.3g}, {iv.high:.3g}]"
    d = welch_difference(low, ref)
    assert f"**{d.diff:+.3g} [{d.low:+.3g}, {d.high:+.3g}]**" in rows["blade_height_m = 0.01"].split(" | ")[column]
    assert "**" not in rows["blade_height_m = 0.015"].split(" | ")[column]
    assert (tmp_path / "blade-fast-tornado.png").stat().st_size > 0


def test_collect_appends_a_second_sweeps_runs_and_replaces_a_rerun(tmp_path, monkeypatch):
    """A study run as two sweeps goes into one results file: --append keeps the first sweep's records
    and name, adds the second's, and a run of the same settings and seed replaces its old record."""
    import mixerlab.runner.status

    monkeypatch.setattr(mixerlab.runner.status, "run_is_complete", lambda run: True)
    monkeypatch.setattr(geometry, "measure", lambda run: {"score": float(run.stem[-1])})

    def sweep(name: str, jobs: list[tuple[float, int]]):
        runs = tmp_path / name / "runs"
        runs.mkdir(parents=True)
        for height, seed in jobs:
            (runs / f"h{height}-{seed}.json").write_text(json.dumps(
                {"job": 0, "impeller.blade_height_m": height, "seed": seed, "outcome": "ok"}))
        return tmp_path / name

    out = tmp_path / "study.json"
    reference = {"impeller.blade_height_m": 0.02}
    assert geometry.collect(sweep("first", [(0.02, 1), (0.02, 2)]), out, reference=reference) == 2
    assert geometry.collect(sweep("second", [(0.01, 1), (0.02, 2)]), out, append=True) == 3
    data = json.loads(out.read_text())
    assert data["sweep"] == "first" and data["reference"] == reference
    runs = sorted((r["settings"]["impeller.blade_height_m"], r["seed"]) for r in data["records"])
    assert runs == [(0.01, 1), (0.02, 1), (0.02, 2)]
    assert geometry.collect(sweep("third", [(0.015, 1)]), out) == 1  # without --append: that sweep alone


def test_a_disc_runs_record_carries_the_rigid_core_targets(tmp_path, monkeypatch):
    """The disc's screen is judged on Fig. 4's core as well: its omega over omega_D and how far out it turns rigidly."""
    from test_targets import analysis

    from mixerlab.report import measures

    disc = analysis("disc", percent_mixed_at=lambda c, rev=13.0: {"quadrants": 65.0, "annuli": 7.0}[c],
                    summary=lambda: {"mixing_constant_per_rev": {"quadrants": 0.3, "annuli": 0.01},
                                     "settled_bed_depth_m": 0.025, "max_overlap_fraction": 0.02})
    monkeypatch.setattr(measures, "analyze_run", lambda path, regions="cells": disc)
    record = geometry.measure(tmp_path / "disc.h5")
    assert record["core_omega_ratio"] == 1.0  # omega_D over 0.1-0.5 R in the analysis
    assert abs(record["core_extent_R"] - 0.525) < 1e-9  # the first bin outside omega_D's 10 % band
    assert np.isnan(record["centroid_plateau_R"])  # a blade target: not the disc's
    assert np.isnan(record["heap_mm"])  # nor is the blade's heap


def test_a_blade_runs_record_carries_its_heap_over_the_bed_between_the_arms(tmp_path, monkeypatch):
    """The paper's "heap in front of the approaching blade" (line 115): the surface 0-30 deg ahead of
    the blade over the surface between its arms, in mm."""
    from test_targets import analysis

    from mixerlab.report import measures

    blade = analysis("blade", percent_mixed_at=lambda c, rev=13.0: {"quadrants": 87.0, "annuli": 75.0}[c],
                     summary=lambda: {"mixing_constant_per_rev": {"quadrants": 0.3, "annuli": 0.2},
                                      "settled_bed_depth_m": 0.025, "max_overlap_fraction": 0.02})
    monkeypatch.setattr(measures, "analyze_run", lambda path, regions="cells": blade)
    assert abs(geometry.measure(tmp_path / "blade.h5")["heap_mm"] - 8.0) < 1e-9


def test_a_setting_that_only_a_later_sweep_moves_labels_only_its_points(tmp_path):
    """A results file whose later sweep moved one more setting (its records name it, the first sweep's
    do not): the first sweep's points keep their labels and the reference, the later point is named by it."""
    records = [_record(0.02, s, 90.0 + s) for s in range(3)] + [_record(0.01, s, 80.0 + s) for s in range(3)]
    later = [_record(0.02, s, 70.0 + s) for s in range(3)]
    for r in later:
        r["settings"]["particles.bed_depth_m"] = 0.023
    (tmp_path / "blade-fast.json").write_text(json.dumps({"sweep": "geometry-blade-fast", "records": records + later}))
    text = geometry.render(tmp_path).read_text()
    rows = {line.split(" | ")[0].lstrip("| "): line for line in text.splitlines() if line.startswith("| ")}
    assert set(rows) == {"point", "reference", "blade_height_m = 0.01", "bed_depth_m = 0.023"}
    assert "Reference: impeller.blade_height_m = 0.02, shell.radius_m = 0.07. 9 runs." in text
    column = [label for _, label, _ in geometry.MEASURES].index("quadrants % mixed at 6 rev") + 2
    assert rows["bed_depth_m = 0.023"].split(" | ")[column].startswith(f"{mean_interval([70.0, 71.0, 72.0]).mean:.3g}")


def test_a_named_reference_stays_the_reference_when_other_points_outnumber_it(tmp_path):
    """A results file that names its reference (a sweep file's `reference`, kept by collect) compares
    every point with it, though a later sweep added more runs of another point."""
    records = [_record(0.02, s, 90.0 + s) for s in range(3)] + [_record(0.01, s, 80.0 + s) for s in range(4)]
    (tmp_path / "blade-fast.json").write_text(json.dumps(
        {"sweep": "geometry-blade-fast", "reference": {"impeller.blade_height_m": 0.02, "shell.radius_m": 0.07},
         "records": records}))
    text = geometry.render(tmp_path).read_text()
    rows = {line.split(" | ")[0].lstrip("| "): line for line in text.splitlines() if line.startswith("| ")}
    assert set(rows) == {"point", "reference", "blade_height_m = 0.01"}
    assert rows["reference"].split(" | ")[1] == "3" and rows["blade_height_m = 0.01"].split(" | ")[1] == "4"


def test_the_particles_and_the_walls_k_t_moved_together_name_the_point_once(tmp_path):
    """A point that moves k_t for particle pairs and for walls alike (the paper's Eq. 2) is labelled
    once by it, and a point that moves them apart names both."""
    records = [_record(0.02, s, 90.0 + s) for s in range(3)]
    pair = {"material.particle_particle.stiffness_t_ratio": 1.0, "material.particle_wall.stiffness_t_ratio": 1.0}
    apart = {"material.particle_particle.stiffness_t_ratio": 1.0, "material.particle_wall.stiffness_t_ratio": 0.5}
    for r in records:
        r["settings"].update({k: 2 / 7 for k in pair})
    for settings, value in ((pair, 80.0), (apart, 70.0)):
        for s in range(3):
            r = _record(0.02, s, value + s)
            r["settings"].update(settings)
            records.append(r)
    reference = {"impeller.blade_height_m": 0.02, "shell.radius_m": 0.07, **{k: 2 / 7 for k in pair}}
    (tmp_path / "blade-fast.json").write_text(json.dumps(
        {"sweep": "geometry-blade-fast", "reference": reference, "records": records}))
    text = geometry.render(tmp_path).read_text()
    rows = {line.split(" | ")[0].lstrip("| ") for line in text.splitlines() if line.startswith("| ")}
    assert rows == {"point", "reference", "stiffness_t_ratio = 1",
                    "stiffness_t_ratio = 1, stiffness_t_ratio = 0.5"}


def test_the_committed_tables_are_what_the_committed_results_render(tmp_path):
    """docs/GEOMETRY.md quotes docs/geometry/tables.md: rendering the committed results files again
    (as a fresh clone does) gives the committed tables, so neither can go stale without the other."""
    import shutil
    from pathlib import Path

    committed = Path(__file__).resolve().parents[1] / "docs" / "geometry"
    for results in committed.glob("*.json"):
        shutil.copy(results, tmp_path)
    rendered = geometry.render(tmp_path).read_text().splitlines()
    assert rendered[1:] == (committed / "tables.md").read_text().splitlines()[1:]  # the first names the folder


def test_a_study_whose_reference_has_not_run_draws_no_empty_tornado(tmp_path):
    """Until the reference point and another have both run there is no difference to draw: no figure,
    and the tables say why (a second render does not keep an earlier figure)."""
    (tmp_path / "blade-mid-tornado.png").write_bytes(b"an earlier figure")
    records = [_record(0.005, 1, 60.0)]
    (tmp_path / "blade-mid.json").write_text(json.dumps(
        {"sweep": "geometry-blade-mid", "reference": {"impeller.blade_height_m": 0.02}, "records": records}))
    text = geometry.render(tmp_path).read_text()
    assert not (tmp_path / "blade-mid-tornado.png").exists()
    assert "(No tornado plot yet: the reference point and another have not both run.)" in text
    assert "![tornado]" not in text


def test_a_lines_window_in_a_band_has_its_edges_where_it_crosses_them():
    """y = 2x + 1 (seeds at +-0.1 about it, so the fit is exact) lies in [4, 8] from x = 1.5 to 3.5;
    y = 10 - 2x from 1 to 3 (edges in increasing order); the bootstrap interval holds each edge and
    is wider where the seeds scatter more."""
    x = np.repeat([1.0, 2.0, 3.0], 3)
    offsets = np.tile([-0.1, 0.0, 0.1], 3)
    up = geometry.window(x, 2 * x + 1 + offsets, 4.0, 8.0)
    assert np.allclose(up.edges, (1.5, 3.5)) and up.slope == pytest.approx(2.0)
    assert up.residual_sd == pytest.approx(np.sqrt(np.sum(offsets ** 2) / 7))
    down = geometry.window(x, 10 - 2 * x + offsets, 4.0, 8.0)
    assert np.allclose(down.edges, (1.0, 3.0))
    for w in (up, down):
        assert all(lo <= e <= hi for e, (lo, hi) in zip(w.edges, w.intervals))
    wide = geometry.window(x, 2 * x + 1 + 5 * offsets, 4.0, 8.0)
    assert all(w[1] - w[0] > n[1] - n[0] for w, n in zip(wide.intervals, up.intervals))


def test_the_window_table_reads_the_one_axis_series_of_a_results_file():
    """Heights 5, 6.5 and 7.5 mm in one shell make a series; the 70 mm shell's single height does not,
    nor does the shell radius (two values). The annuli row is window() of those nine seeds."""
    rng = np.random.default_rng(3)
    records = []
    for h in (0.005, 0.0065, 0.0075):
        for seed in (1, 2, 3):
            records.append({"settings": {"impeller.blade_height_m": h, "shell.radius_m": 0.08}, "seed": seed,
                            "impeller": "blade", "annuli_13": 66 + 7000 * (h - 0.005) + rng.normal(0, 0.5)})
    records.append({"settings": {"impeller.blade_height_m": 0.005, "shell.radius_m": 0.07}, "seed": 1,
                    "impeller": "blade", "annuli_13": 63.5})
    assert list(geometry.series(records)) == [("impeller.blade_height_m", "radius_m = 0.08")]
    rows = [line for line in geometry.window_table(records) if "annuli" in line]
    nine = records[:9]
    w = geometry.window([r["settings"]["impeller.blade_height_m"] for r in nine], [r["annuli_13"] for r in nine],
                        70.0, 80.0)
    assert len(rows) == 1 and f"{w.edges[0]:.4g} [{w.intervals[0][0]:.4g}, {w.intervals[0][1]:.4g}]" in rows[0]
    assert f"{w.edges[1]:.4g}" in rows[0] and "beyond the runs" not in rows[0]
