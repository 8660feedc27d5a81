"""`mixerlab analyze` and `mixerlab reproduce`: the paper's figures and tables as PNG, Markdown and HTML.

reproduce runs the blade and the disc case of a fidelity (fast or paper) and measures each by
quadrants and by annuli: the colour labels never enter the physics, so the quadrant and annulus
presets of one impeller follow the very same trajectory (bit for bit), and one run serves both.
"""
from __future__ import annotations

import base64
import html
import json
import math
import mimetypes
from pathlib import Path

from markdown_it import MarkdownIt

from mixerlab.report.figures import run_figures, table1_figure
from mixerlab.report.measures import PAPER_COLOURINGS, PAPER_OSCILLATION_HZ, PAPER_TABLE_1, TABLE_1_REVOLUTIONS, RunAnalysis, analyze_run

ASSUMPTIONS = ("The paper does not give the mixer's dimensions: each run's mixer below is an assumption of its "
               "preset (see the presets' comments and docs/PRESETS.md).")


def _section(a: RunAnalysis, figures: dict[str, Path]) -> list[str]:
    s = a.summary()
    regions = "cubic cells" if a.cov_regions == "cells" else "spheres centred at grid points, of the volume of cubes"
    lines = [f"## {a.name} ({a.impeller}, {a.rpm:g} rpm)", "", f"Mixer: {a.mixer}.", "",
             f"CoV grid: {regions} of {a.cell_diameters:g} mean particle diameters "
             f"({1e3 * a.cell_diameters * a.diameter_m:.3g} mm).", "",
             *([] if a.complete else [f"**{a.status}**: every value below is at the end of what was run.", ""]),
             f"{s['revolutions_after_recolour']:.1f} revolutions after the recolour.", "",
             "| measure | quadrants | annuli |", "|---|---|---|"]
    for key, label in (("percent_mixed_at_recolour", "% mixed at the recolour (grid)"),
                       ("percent_mixed_at_13_rev", "% mixed after 13 rev"),
                       ("percent_from_start_at_13_rev", "% mixed after 13 rev, from the recolour state"),
                       ("lacey_at_13_rev", "Lacey index after 13 rev"),
                       ("paper_percent_mixed", "paper, Table 1")):
        row = [f"{s[key][c]:.3g}" if s[key].get(c) is not None else "-" for c in PAPER_COLOURINGS]
        lines.append(f"| {label} | " + " | ".join(row) + " |")
    lines += ["", f"- settled bed: {1e3 * s['settled_bed_depth_m']:.1f} mm deep, solids fraction "
              f"{s['settled_solids_fraction']:.3f}",
              "- mixing constant k of CoV = CoV_r + (CoV_0 - CoV_r) exp(-k n): " + ", ".join(
                  f"{c} {k:.3g} / rev" for c, k in s["mixing_constant_per_rev"].items()),
              f"- core (r < R/2) angular velocity: {s['omega_core_rad_s']:.2f} rad/s = "
              f"{s['omega_core_over_impeller']:.2f} of the impeller's {s['impeller_omega_rad_s']:.2f} rad/s; "
              f"Knight's omega_D = {s['knight_omega_rad_s']:.2f} rad/s"]
    if len(s["core_omega_by_layer_rad_s"]) >= 2 and s["core_spin_by_layer_rad_s"] and s["first_layer_cover"]:
        lines.append(f"- the core's first and second layer of particles above the floor turn at "
                     f"{s['core_omega_by_layer_rad_s'][0]:.2f} and {s['core_omega_by_layer_rad_s'][1]:.2f} rad/s; "
                     f"the first spins about the radial direction at {s['core_spin_by_layer_rad_s'][0]:.1f} rad/s "
                     f"(rolling between the floor and the bed); it covers {s['first_layer_cover'][0]:.3f} of the "
                     f"core's floor at the recolour and {s['first_layer_cover'][1]:.3f} at the end")
    if math.isfinite(s["max_overlap_fraction"]):
        lines.append(f"- largest overlap of the run: {100 * s['max_overlap_fraction']:.1f} % of a contact diameter "
                     f"(in the frame interval ending at t = {s['max_overlap_t_s']:.2f} s)")
    if a.load is not None:
        lines.append(f"- impeller over the run stage (after the recolour): mean torque {s['mean_torque_run_Nm']:.3g} N m "
                     f"(what the motor supplies against the bed), mean power {s['mean_power_run_W']:.3g} W")
    for name, osc in s["oscillation"].items():
        lines.append(f"- dominant oscillation of the {name.replace('_', ' ')}: {osc['hz']:.2f} Hz = "
                     f"{osc['impeller_multiple']:.2f} x the impeller frequency, false alarm {osc['false_alarm']:.3f} "
                     f"(paper, blade: {PAPER_OSCILLATION_HZ} Hz)")
    lines.append(f"- the bed turns at {s['bulk_omega_over_impeller']:.3f} of the impeller's angular velocity "
                 f"(the mean omega of every particle over the last {a.omega_window_s:.1f} s)")
    lines.append("")
    for title, path in figures.items():
        lines += [f"![{title}]({path.name})", ""]
    return lines


def write_report(analyses: list[RunAnalysis], out: Path, title: str) -> tuple[Path, Path, Path]:
    """report.md, report.html (figures embedded) and summary.json in out/."""
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"# {title}", "", ASSUMPTIONS, ""]
    table = table1_figure(analyses, out / "table1.png")
    lines += [f"## Table 1: % mixed after {TABLE_1_REVOLUTIONS:.0f} revolutions", "",
              "| case | MixerLab | at revolutions | run | paper |", "|---|---|---|---|---|"]
    for a in analyses:
        for c in PAPER_COLOURINGS:
            paper = PAPER_TABLE_1.get((a.impeller, c))
            lines.append(f"| {a.impeller} {c} | {a.percent_mixed_at(c):.0f} % | {a.revolutions_at():.1f} | "
                         f"{'complete' if a.complete else 'INCOMPLETE'} | " + (f"{paper:.0f} % |" if paper is not None else "- |"))
    lines += ["", f"![Table 1]({table.name})", ""]
    for a in analyses:
        lines += _section(a, run_figures(a, out))
    md, text = out / "report.md", "\n".join(lines)
    md.write_text(text)
    summary = out / "summary.json"
    summary.write_text(json.dumps([a.summary() for a in analyses], indent=2, default=float))
    page = out / "report.html"
    page.write_text(markdown_page(text, out, title))
    return md, page, summary


def markdown_page(text: str, folder: Path, title: str) -> str:
    """A self-contained HTML page of the Markdown text (CommonMark with tables, by markdown-it-py; raw
    HTML in it is escaped): each image it names in folder is inlined as a data URL, and a paragraph
    that opens in bold (the INCOMPLETE warning) is red."""
    md = MarkdownIt("commonmark", {"html": False}).enable("table")
    tokens = md.parse(text)
    for i, token in enumerate(tokens):
        if token.type == "paragraph_open":
            first = next((c for c in tokens[i + 1].children or [] if c.type != "text" or c.content), None)
            if first is not None and first.type == "strong_open":
                token.attrSet("class", "warning")
        for child in token.children or []:
            src = child.attrGet("src") if child.type == "image" else None
            if src and (folder / src).is_file():
                kind = mimetypes.guess_type(src)[0] or "application/octet-stream"
                child.attrSet("src", f"data:{kind};base64,{base64.b64encode((folder / src).read_bytes()).decode()}")
    style = ("body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:2px 8px}img{max-width:100%}.warning{color:#b00}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{style}</style></head><body>{md.renderer.render(tokens, md.options, {})}</body></html>")


def analyze(run_path: Path, out: Path, cell_diameters: float = 3.5, regions: str = "cells") -> dict:
    """`mixerlab analyze`: figures and report of one run file (CoV grid cells of cell_diameters mean
    particle diameters); returns its summary."""
    analysis = analyze_run(run_path, cell_diameters, regions=regions)
    write_report([analysis], out, f"MixerLab analysis of {run_path.name}")
    return analysis.summary()


