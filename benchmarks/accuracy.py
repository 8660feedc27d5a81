"""Speed against error (issue 7): the sweep of mixerlab.accuracy as a table and a Pareto plot.

    python benchmarks/accuracy.py [--factors "dt/t_c" precision ...] [--revolutions 2] [--out docs/accuracy]
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from mixerlab.accuracy import FACTORS, errors, sweep  # noqa: E402
from mixerlab.config import Config  # noqa: E402
from mixerlab.accuracy import PRESET  # noqa: E402


def table(rows: list[dict]) -> str:
    out = ["| factor | value | outcome | wall s / sim s | restitution err | bed depth err | solids frac err | "
           "blade quadrants pts | disc annuli pts | disc omega(r) err |", "|---|---|---|---|---|---|---|---|---|---|"]
    fmt = lambda v, p: "-" if v is None or (isinstance(v, float) and math.isnan(v)) else p.format(v)  # noqa: E731
    for r in rows:
        value = f"1/{1 / r['value']:.0f}" if r["factor"] == "dt/t_c" else str(r["value"])
        out.append(f"| {r['factor']} | {value}{' (ref)' if r['reference'] else ''} | {r['outcome']} | "
                   f"{fmt(r['wall_per_sim_s'], '{:.1f}')} | {fmt(100 * r['restitution_error'], '{:.2f} %')} | "
                   f"{fmt(100 * r['bed_depth_error'], '{:.2f} %')} | {fmt(r['solids_fraction_error'], '{:.4f}')} | "
                   f"{fmt(r['blade_quadrants_pts'], '{:+.1f}')} | {fmt(r['disc_annuli_pts'], '{:+.1f}')} | "
                   f"{fmt(100 * r['disc_omega_error'], '{:.1f} %')} |")
    return "\n".join(out)


def pareto(rows: list[dict], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for factor in FACTORS:
        pts = [(r["wall_per_sim_s"], abs(r["blade_quadrants_pts"])) for r in rows
               if r["factor"] == factor and not r["reference"] and r["outcome"] == "ok"]
        if pts:
            ax.plot(*zip(*pts), "o", label=factor)
    ax.axhline(2.0, ls="--", color="0.5", label="2 points")
    ax.set_xlabel("wall time per simulated second [s]")
    ax.set_ylabel("|% mixed - reference| (blade quadrants) [points]")
    ax.set_xscale("log")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--factors", nargs="+", default=list(FACTORS))
    ap.add_argument("--revolutions", type=float, default=2.0)
    ap.add_argument("--out", type=Path, default=Path("docs/accuracy"))
    args = ap.parse_args(argv)
    base = Config.from_toml(PRESET)
    results = sweep(base, args.factors, args.revolutions)
    rows = errors(results, base.material.particle_particle.restitution)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "accuracy.json").write_text(json.dumps(rows, indent=1, default=float))
    pareto(rows, args.out / "pareto.png")
    print(table(rows))


if __name__ == "__main__":
    main()
