"""The ladder of fidelities side by side: one Markdown table of every reproduced result, from the
summary.json that `mixerlab reproduce` writes for each rung.

    python -m mixerlab.report.ladder docs/reproduction    # reads fast/, mid/, paper/, paper-estimate/ summary.json

A rung whose summary is missing shows "not run"; a run that did not finish its protocol is marked
"(incomplete)" and its values are at the revolutions it reached.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from mixerlab.report.measures import PAPER_OSCILLATION_HZ, PAPER_TABLE_1
from mixerlab.report.rungs import RUNGS

CELLS = (("blade", "quadrants"), ("blade", "annuli"), ("disc", "quadrants"), ("disc", "annuli"))


def _get(summary: dict, *keys):
    for key in keys:
        if not isinstance(summary, dict) or key not in summary:
            return math.nan
        summary = summary[key]
    return summary


def _fmt(value, spec: str) -> str:
    return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) else format(value, spec)


def _omega_at(summary: dict, r_over_R: float) -> float:
    """omega [rad/s] of the profile bin nearest r/R."""
    profile = summary.get("omega_profile") or []
    return min(profile, key=lambda p: abs(p[0] - r_over_R))[1] if profile else math.nan


def _layer(summary: dict, key: str, k: int) -> float:
    """Layer k of a by-layer list in the summary (NaN when the summary predates it or the layer is empty)."""
    values = summary.get(key) or []
    return values[k] if k < len(values) else math.nan


def rows(runs: dict[str, dict[str, dict]]) -> list[tuple[str, str, list[str]]]:
    """(result, paper's value, one cell per rung) for runs[rung][impeller] = summary."""
    def cell(rung, impeller, text):
        s = runs.get(rung, {}).get(impeller)
        if s is None:
            return "not run"
        return text(s) + ("" if s.get("complete", True) else f" (incomplete, {s['revolutions_after_recolour']:.1f} rev)")

    def line(label, paper, impeller, text):
        return label, paper, [cell(rung, impeller, text) for rung, _ in RUNGS]

    out = []
    for impeller, colouring in CELLS:
        out.append(line(f"Table 1, {impeller} {colouring}: % mixed after 13 rev (from the recolour state)",
                        f"{PAPER_TABLE_1[(impeller, colouring)]:.0f} %", impeller,
                        lambda s, c=colouring: f"{_fmt(_get(s, 'percent_mixed_at_13_rev', c), '.0f')} % "
                                               f"({_fmt(_get(s, 'percent_from_start_at_13_rev', c), '.0f')} %)"))
    out.append(line("disc: rigid core omega (r < R/2) / Knight's omega_D", "about 1", "disc",
                    lambda s: f"{_fmt(_get(s, 'omega_core_rad_s'), '.2f')} rad/s = "
                              f"{_fmt(_get(s, 'omega_core_rad_s') / _get(s, 'knight_omega_rad_s'), '.2f')}"))
    out.append(line("disc: omega over 0.85 R < r < 0.90 R / omega_D", "falls toward the wall", "disc",
                    lambda s: _fmt(_omega_at(s, 0.9) / _get(s, "knight_omega_rad_s"), ".2f")))
    out.append(line("disc: core omega of the first / second layer of particles / omega_D; the first's spin "
                    "about r [rad/s]", "rigid core", "disc",
                    lambda s: f"{_fmt(_layer(s, 'core_omega_by_layer_rad_s', 0) / _get(s, 'knight_omega_rad_s'), '.2f')} / "
                              f"{_fmt(_layer(s, 'core_omega_by_layer_rad_s', 1) / _get(s, 'knight_omega_rad_s'), '.2f')}; "
                              f"{_fmt(_layer(s, 'core_spin_by_layer_rad_s', 0), '.1f')}"))
    for impeller in ("disc", "blade"):
        out.append(line(f"{impeller}: revolutions until the quadrant centroids reach half their radius",
                        "just over 1 (disc)" if impeller == "disc" else "-", impeller,
                        lambda s: _fmt(_get(s, "centroid_half_revolutions"), ".1f")))
    out.append(line("blade: dominant oscillation of the quadrants' centroid radii / of their mean / of the "
                    "quadrant CoV [Hz]", f"{PAPER_OSCILLATION_HZ} Hz", "blade",
                    lambda s: f"{_fmt(_get(s, 'oscillation', 'quadrant_centroids', 'hz'), '.2f')} / "
                              f"{_fmt(_get(s, 'oscillation', 'centroid_radius', 'hz'), '.2f')} / "
                              f"{_fmt(_get(s, 'oscillation', 'quadrant_cov', 'hz'), '.2f')}"))
    for impeller in ("blade", "disc"):
        out.append(line(f"{impeller}: settled bed depth [mm], solids fraction", "25 mm", impeller,
                        lambda s: f"{_fmt(1e3 * _get(s, 'settled_bed_depth_m'), '.1f')}, "
                                  f"{_fmt(_get(s, 'settled_solids_fraction'), '.3f')}"))
    for impeller, colouring in CELLS:
        out.append(line(f"mixing constant k [1/rev], {impeller} {colouring}", "-", impeller,
                        lambda s, c=colouring: _fmt(_get(s, "mixing_constant_per_rev", c), ".3g")))
    for impeller in ("blade", "disc"):
        out.append(line(f"{impeller}: largest overlap of the run [% of a contact diameter]", "-", impeller,
                        lambda s: _fmt(100 * _get(s, "max_overlap_fraction"), ".1f")))
    for impeller in ("blade", "disc"):
        out.append(line(f"{impeller}: mean torque [mN m], power [W] in the run stage", "-", impeller,
                        lambda s: f"{_fmt(1e3 * _get(s, 'mean_torque_run_Nm'), '.3g')}, "
                                  f"{_fmt(_get(s, 'mean_power_run_W'), '.3g')}"))
    return out


def load(folder: Path) -> dict[str, dict[str, dict]]:
    """runs[rung][impeller] from folder/RUNG/summary.json where present."""
    runs = {}
    for rung, _ in RUNGS:
        path = folder / rung / "summary.json"
        if path.is_file():
            runs[rung] = {s["impeller"]: s for s in json.loads(path.read_text())}
    return runs


def table(runs: dict[str, dict[str, dict]]) -> str:
    """The ladder as a Markdown table."""
    head = ["| result | paper | " + " | ".join(title for _, title in RUNGS) + " |",
            "|---|---|" + "---|" * len(RUNGS)]
    return "\n".join(head + [f"| {label} | {paper} | " + " | ".join(cells) + " |" for label, paper, cells in rows(runs)])


if __name__ == "__main__":
    print(table(load(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/reproduction"))))
