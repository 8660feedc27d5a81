"""The geometry study (issue 27): each unstated dimension's effect on the paper's targets, with intervals.

    python -m mixerlab.report.geometry collect SWEEP_DIR RESULTS.json   # measure a sweep's finished runs
    python -m mixerlab.report.geometry collect SWEEP_DIR RESULTS.json --append   # add them to its other runs
    python -m mixerlab.report.geometry collect ... --reference SWEEP.toml   # compare with that sweep's reference
    python -m mixerlab.report.geometry render docs/geometry              # tables and the tornado plot

`collect` measures every complete run of a sweep folder (`mixerlab sweep --out SWEEP_DIR`) with
today's analysis (report.measures.analyze_run, whose summary has the targets of report/targets.py,
and the CoV over the paper's centred regions beside the cells) and writes one small JSON record a
run: the sweep's settings, the seed and the measured numbers. Run files stay where they are. `render`
reads every RESULTS.json in the folder (so a fresh clone regenerates everything from the committed
results), scores each record from its targets' values (record_score, so every score uses today's
targets), groups the records by point, and writes `tables.md` (each point's mean and 95 % t interval
over its seeds for every measure, and its Welch difference from the study's reference point; and, for
each series of runs that differ in one setting only over at least 3 values, where a least-squares
line through its seeds lies within each target's tolerance, with bootstrap intervals: `window`) and
`tornado.png` (the differences of three measures, one bar an unknown, with their intervals).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mixerlab.analysis.stats import mean_interval, welch_difference
from mixerlab.io.sweep_file import load_sweep

MEASURES = (  # (key in a record, label, unit)
    ("quadrants_13", "quadrants % mixed at 13 rev", "%"),
    ("annuli_13", "annuli % mixed at 13 rev", "%"),
    ("quadrants_6", "quadrants % mixed at 6 rev", "%"),
    ("annuli_6", "annuli % mixed at 6 rev", "%"),
    ("k_quadrants", "k quadrants", "1/rev"),
    ("k_annuli", "k annuli", "1/rev"),
    ("quadrants_13_centred", "quadrants % at 13 rev, centred regions", "%"),
    ("annuli_13_centred", "annuli % at 13 rev, centred regions", "%"),
    ("oscillation_centroid_ratio", "oscillation / rotation rate: the quadrants' centroid lines, run stage", ""),
    ("oscillation_centroid_false_alarm", "its false alarm", ""),
    ("oscillation_quadrant_false_alarm", "the largest false alarm of a quadrant's line alone", ""),
    ("oscillation_next_ratio", "the quadrants' centroid lines: the next peak / rotation rate", ""),
    ("oscillation_next_power", "its power over the highest's", ""),
    ("oscillation_ratio", "CoV oscillation / rotation rate, first 6 rev", ""),
    ("oscillation_cov_false_alarm", "its false alarm", ""),
    ("bulk_omega_ratio", "bulk omega / impeller omega, last 4 s", ""),
    ("centroid_omega_ratio", "quadrant centroids' omega / impeller omega, run stage", ""),
    *((f"oscillation_third_{i}", f"the quadrants' centroid lines / rotation rate, {name} third of the run stage", "")
      for i, name in enumerate(("first", "second", "last"), 1)),
    *((f"centroid_omega_third_{i}", f"quadrant centroids' omega / impeller omega, {name} third", "")
      for i, name in enumerate(("first", "second", "last"), 1)),
    ("rate_peak_rev", "quadrant rate peak", "rev"),
    ("rate_top_from_rev", "quadrant rate within 80 % of its peak from", "rev"),
    ("rate_top_until_rev", "... until", "rev"),
    ("centroid_plateau_R", "centroid plateau, rev 5-8", "R"),
    ("core_omega_ratio", "disc core omega / omega_D, 0.1-0.5 R", ""),
    ("core_extent_R", "disc rigid core extent", "R"),
    ("heap_mm", "blade heap: surface 0-30 deg ahead over the surface between arms", "mm"),
    ("score", "score against the paper (its impeller's targets)", ""),
)
TORNADO = ("quadrants_6", "annuli_6", "k_annuli")
REFERENCE = "reference"


def measure(path: Path) -> dict:
    """One run's numbers for the study: both CoV regions, and the targets of its impeller under their keys."""
    from mixerlab.report.measures import analyze_run, heap_rise_m
    from mixerlab.report.targets import (TARGETS, cov_oscillation, lines_by_third, next_line,
                                         oscillation_false_alarm, quadrant_false_alarm, rate_top)

    cells = analyze_run(path)
    centred = analyze_run(path, regions="centred")
    summary = cells.summary()
    cov_ratio, cov_false_alarm = cov_oscillation(cells)
    top_from, top_until = rate_top(cells)
    next_ratio, next_power = next_line(cells)
    thirds = lines_by_third(cells)
    return {
        "impeller": cells.impeller,
        **{t.key: math.nan for t in TARGETS},
        **{t.key: t.measure(cells) for t in TARGETS if t.impeller == cells.impeller},
        "quadrants_6": cells.percent_mixed_at("quadrants", 6.0), "annuli_6": cells.percent_mixed_at("annuli", 6.0),
        "k_quadrants": summary["mixing_constant_per_rev"]["quadrants"],
        "k_annuli": summary["mixing_constant_per_rev"]["annuli"],
        "quadrants_13_centred": centred.percent_mixed_at("quadrants"),
        "annuli_13_centred": centred.percent_mixed_at("annuli"),
        "oscillation_centroid_false_alarm": oscillation_false_alarm(cells),
        "oscillation_quadrant_false_alarm": quadrant_false_alarm(cells),
        "oscillation_next_ratio": next_ratio, "oscillation_next_power": next_power,
        "oscillation_ratio": cov_ratio, "oscillation_cov_false_alarm": cov_false_alarm,
        "bulk_omega_ratio": cells.bulk_omega_ratio, "centroid_omega_ratio": cells.centroid_omega_ratio,
        **{f"oscillation_third_{i}": ratio for i, (ratio, _) in enumerate(thirds, 1)},
        **{f"centroid_omega_third_{i}": turning for i, (_, turning) in enumerate(thirds, 1)},
        "rate_top_from_rev": top_from, "rate_top_until_rev": top_until,
        "heap_mm": 1e3 * heap_rise_m(cells),
        "settled_bed_depth_m": summary["settled_bed_depth_m"], "max_overlap_fraction": summary["max_overlap_fraction"],
    }


def record_score(record: dict) -> float:
    """A record's score against the paper: report.targets' score of its impeller's targets, read from
    the record's keys."""
    from mixerlab.report.targets import record_rows, score

    return score(record_rows(record, _impeller(record)))


def _impeller(record: dict) -> str:
    """A record's impeller; records written before 2026-12-25 name none: a disc's hold its core's omega."""
    core = record.get("core_omega_ratio")
    return record.get("impeller") or ("disc" if core is not None and math.isfinite(core) else "blade")


def collect(sweep_dir: Path, out: Path, append: bool = False, reference: dict | None = None) -> int:
    """Measure the sweep's finished runs (a job record beside a complete run) into out; returns how many.
    With `append`, out's records of other runs (settings and seed) are kept and its sweep name and
    reference too: a study whose points ran as several sweeps goes into one results file. `reference`
    (settings, e.g. a sweep file's `reference`) names the point the others are compared with."""
    from mixerlab.runner.status import run_is_complete

    records = []
    for job in sorted((sweep_dir / "runs").glob("*.json")):
        record = json.loads(job.read_text())
        run = job.with_suffix(".h5")
        if record.get("outcome") != "ok" or not run_is_complete(run):
            continue
        keys = list(record)
        settings = {k: record[k] for k in keys[keys.index("job") + 1:keys.index("seed")]}  # the sweep's axes
        records.append({"settings": settings, "seed": record["seed"], "particles": record.get("particles"),
                        "wall_s": record.get("wall_s"),
                        "particle_steps_per_s": record.get("particle_steps_per_s"), **measure(run)})
    name = sweep_dir.name
    if append and out.exists():
        old = json.loads(out.read_text())
        new = {_run_key(r) for r in records}
        name, records = old["sweep"], [r for r in old["records"] if _run_key(r) not in new] + records
        reference = reference or old.get("reference")
    data = {"sweep": name, **({"reference": reference} if reference else {}), "records": records}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=1, default=_plain) + "\n")
    return len(records)


def _run_key(record: dict) -> str:
    return json.dumps([record["settings"], record["seed"]], sort_keys=True)


def _plain(value):
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _label(settings: dict, reference: dict) -> str:
    """The point's name: the settings that differ from the reference's, or 'reference'. A setting that
    only some sweeps of a results file move is missing from the others' records: at the base preset's.
    Settings named alike and moved alike (k_t of the particles and of the walls) are named once."""
    moved = [_setting(k, f"{v:g}") for k, v in settings.items() if reference.get(k) != v]
    moved += [_setting(k, "the base's") for k, v in reference.items() if v is not None and k not in settings]
    return ", ".join(dict.fromkeys(moved)) or REFERENCE


def _setting(key: str, value: str) -> str:
    """A setting as the tables name it: its last key part = value."""
    return f"{key.split('.')[-1]} = {value}"


def points(records: list[dict], given: dict | None = None) -> tuple[dict, dict]:
    """(point label -> its records, the reference's settings: `given`'s, else the most common value
    of each setting; None where the reference does not name a setting)."""
    keys = sorted({k for r in records for k in r["settings"]})
    reference = {}
    for k in keys:
        values = [r["settings"].get(k) for r in records]
        reference[k] = given.get(k) if given else max(set(values), key=values.count)
    grouped: dict[str, list[dict]] = {}
    for r in records:
        grouped.setdefault(_label(r["settings"], reference), []).append(r)
    return grouped, reference


def _values(records: list[dict], key: str) -> list[float]:
    return [float(r[key]) for r in records if r.get(key) is not None and math.isfinite(float(r[key]))]


def table(grouped: dict) -> list[str]:
    """Markdown: a row a point, a column a measure: mean [95 % interval] (n), and the difference from
    the reference with its Welch interval, bold where the interval excludes 0."""
    ref = grouped.get(REFERENCE, [])
    head = ["point", "seeds"] + [f"{label} [{unit}]" if unit else label for _, label, unit in MEASURES]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in sorted(grouped, key=lambda n: (n != REFERENCE, n)):
        cells = [name, str(len(grouped[name]))]
        for key, _, _ in MEASURES:
            values = _values(grouped[name], key)
            if not values:
                cells.append("-")
                continue
            iv = mean_interval(values)
            text = f"{iv.mean:.3g}" + (f" [{iv.low:.3g}, {iv.high:.3g}]" if iv.n > 1 else "")
            if name != REFERENCE and len(_values(ref, key)) > 1 and len(values) > 1:
                d = welch_difference(values, _values(ref, key))
                shown = f"{d.diff:+.3g} [{d.low:+.3g}, {d.high:+.3g}]"
                text += "; " + (f"**{shown}**" if d.low > 0 or d.high < 0 else shown)
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def tornado(grouped: dict, path: Path) -> None:
    """One panel a measure of TORNADO: each unknown's difference from the reference, with its interval."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = [n for n in grouped if n != REFERENCE]
    ref = grouped.get(REFERENCE, [])
    fig = Figure(figsize=(4 * len(TORNADO) + 2, 0.5 * len(names) + 1.5), layout="constrained")
    FigureCanvasAgg(fig)
    labels = dict((k, label) for k, label, _ in MEASURES)
    for i, key in enumerate(TORNADO):
        ax = fig.add_subplot(1, len(TORNADO), i + 1)
        diffs = []
        for name in names:
            a, b = _values(grouped[name], key), _values(ref, key)
            d = welch_difference(a, b) if len(a) > 1 and len(b) > 1 else None
            diffs.append((name, d.diff if d else (sum(a) / len(a) - sum(b) / len(b) if a and b else math.nan),
                          (d.diff - d.low) if d else 0.0))
        diffs.sort(key=lambda x: abs(x[1]) if math.isfinite(x[1]) else -1)
        y = range(len(diffs))
        ax.barh(list(y), [d for _, d, _ in diffs], xerr=[e for _, _, e in diffs], color="#457b9d", capsize=3)
        ax.axvline(0, color="k", lw=0.8)
        ax.set_yticks(list(y), [n for n, _, _ in diffs] if i == 0 else [""] * len(diffs))
        ax.set_title(labels[key], fontsize=9)
        ax.set_xlabel("difference from the reference")
    fig.savefig(path, dpi=110)


@dataclass(frozen=True)
class Window:
    """Where a least-squares line through a series' seeds lies inside a target's tolerance band: the
    axis values at which it crosses the band's two edges, in increasing order (NaN for a flat line),
    each with the 2.5-97.5 % of bootstrap fits (each axis value's seeds resampled), and the line's
    slope [target unit / axis unit] and residual sd."""

    edges: tuple[float, float]
    intervals: tuple[tuple[float, float], tuple[float, float]]
    slope: float
    residual_sd: float


def window(x, y, low: float, high: float, draws: int = 4000, seed: int = 1) -> Window:
    """The Window of the line through (x, y) in [low, high]; x must hold at least two distinct values."""
    x, y = np.asarray(x, float), np.asarray(y, float)

    def edges(xs, ys):
        slope, intercept = np.polyfit(xs, ys, 1)
        if slope == 0:
            return slope, intercept, (math.nan, math.nan)
        return slope, intercept, tuple(sorted(((low - intercept) / slope, (high - intercept) / slope)))

    slope, intercept, best = edges(x, y)
    rng = np.random.default_rng(seed)
    groups = [np.flatnonzero(x == v) for v in np.unique(x)]
    fits = np.array([edges(x[pick], y[pick])[2] for pick in
                     (np.concatenate([rng.choice(g, len(g)) for g in groups]) for _ in range(draws))])
    spread = tuple(tuple(np.nanpercentile(fits[:, i], [2.5, 97.5])) for i in range(2))
    dof = max(len(x) - 2, 1)
    return Window(best, spread, float(slope), float(np.sqrt(np.sum((y - slope * x - intercept) ** 2) / dof)))


def series(records: list[dict]) -> dict[tuple[str, str], list[dict]]:
    """The records that differ in one setting only, where it takes at least 3 values: (that setting,
    the others as text) -> records."""
    found: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        for axis, value in r["settings"].items():
            if isinstance(value, (int, float)):
                rest = ", ".join(dict.fromkeys(_setting(k, f"{v:g}") for k, v in sorted(r["settings"].items())
                                               if k != axis))
                found.setdefault((axis, rest), []).append(r)
    return {k: rs for k, rs in found.items() if len({r["settings"][k[0]] for r in rs}) >= 3}


def window_table(records: list[dict]) -> list[str]:
    """Markdown: for each series and each target of its impeller, where the line through its seeds
    lies within the target's tolerance (`window`); an edge outside the series' span is marked."""
    from mixerlab.report.targets import TARGETS

    lines = ["| series | target: paper +- tolerance | the line within it: from, to | slope, residual sd |",
             "|---|---|---|---|"]
    for (axis, rest), rs in sorted(series(records).items()):
        impeller = _impeller(rs[0])
        values = sorted({r["settings"][axis] for r in rs})
        for t in (t for t in TARGETS if t.impeller == impeller):
            seen = [r for r in rs if r.get(t.key) is not None and math.isfinite(float(r[t.key]))]
            if len({r["settings"][axis] for r in seen}) < 3:
                continue
            w = window([r["settings"][axis] for r in seen], [float(r[t.key]) for r in seen],
                       t.paper - t.tolerance, t.paper + t.tolerance)
            ends = [f"{e:.4g} [{lo:.4g}, {hi:.4g}]" + ("" if values[0] <= e <= values[-1] else " (beyond the runs)")
                    for e, (lo, hi) in zip(w.edges, w.intervals)]
            lines.append(f"| {axis.split('.')[-1]} over {', '.join(f'{v:g}' for v in values)} ({len(seen)} runs); "
                         f"{rest} | {t.name}: {t.paper:g} +- {t.tolerance:g} | {ends[0]}; {ends[1]} | "
                         f"{w.slope:.3g}, {w.residual_sd:.3g} |")
    return lines if len(lines) > 2 else []


def render(folder: Path) -> Path:
    """tables.md and tornado.png for each RESULTS.json in folder (one section a sweep)."""
    lines = ["# The geometry study's tables (written by `python -m mixerlab.report.geometry render "
             f"{folder}`)", ""]
    for results in sorted(folder.glob("*.json")):
        data = json.loads(results.read_text())
        records = [{**r, "score": record_score(r)} for r in data["records"]]
        grouped, reference = points(records, data.get("reference"))
        figure = folder / f"{results.stem}-tornado.png"
        figure.unlink(missing_ok=True)
        settings = ", ".join(f"{k} = {v:g}" for k, v in reference.items() if v is not None)
        lines += [f"## {data['sweep']}", "", f"Reference: {settings}. {len(data['records'])} runs.", "",
                  *table(grouped), ""]
        if REFERENCE in grouped and len(grouped) > 1:  # a difference to draw
            tornado(grouped, figure)
            lines += [f"![tornado]({figure.name})", ""]
        else:
            lines += ["(No tornado plot yet: the reference point and another have not both run.)", ""]
        windows = window_table(records)
        if windows:
            lines += ["Where a least-squares line through a series' seeds lies within each target's tolerance "
                      "(`report.geometry.window`: 95 % of 4 000 bootstrap fits, each value's seeds resampled; "
                      "with 3 seeds a value it understates the spread):", "", *windows, ""]
    out = folder / "tables.md"
    out.write_text("\n".join(lines))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mixerlab.report.geometry", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    c = sub.add_parser("collect", help="measure a sweep's finished runs into a results file")
    c.add_argument("sweep_dir", type=Path)
    c.add_argument("out", type=Path)
    c.add_argument("--append", action="store_true", help="keep the results file's records of other runs")
    c.add_argument("--reference", type=Path, metavar="SWEEP.toml",
                   help="the sweep file whose `reference` point the others are compared with (kept by --append)")
    r = sub.add_parser("render", help="tables.md and the tornado plots from the results files in a folder")
    r.add_argument("folder", type=Path)
    args = p.parse_args(argv)
    if args.what == "collect":
        reference = load_sweep(str(args.reference)).reference if args.reference else None
        print(f"{collect(args.sweep_dir, args.out, args.append, reference)} runs measured into {args.out}")
    else:
        print(f"wrote {render(args.folder)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
