"""`mixerlab analyze RUN.h5 [--out DIR] [--json] [--cell-diameters D] [--cov-regions cells|centred]`: the paper's figures and a report
of one run file. Imports no Taichi."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mixerlab.cli.subcommand import Subcommand, existing_run_file
from mixerlab.settings.errors import UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run file (.h5) written by mixerlab run")
    p.add_argument("--out", type=Path, default=None, help="folder for the figures and report (default RUN-report/)")
    p.add_argument("--json", action="store_true", help="print the summary numbers as JSON")
    add_grid(p)
    p.add_argument("--cov-regions", choices=("cells", "centred"), default="cells",
                   help="the CoV's regions: disjoint cubic cells (default), or the paper's 'region centred at each "
                        "grid point' (spheres of a cell's volume, points half a cell apart)")


def add_grid(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cell-diameters", type=float, default=3.5, metavar="D",
                   help="CoV grid cell size in mean particle diameters (default 3.5; the paper does not give its own)")


def cell_diameters(args: argparse.Namespace) -> float:
    if not args.cell_diameters > 0:
        raise UsageError(f"--cell-diameters = {args.cell_diameters}: must be a number > 0 (mean particle diameters)")
    return args.cell_diameters


def handler(args: argparse.Namespace) -> int:
    from mixerlab.report.reproduction import analyze

    run = existing_run_file(args.run)
    out = args.out or run.with_name(run.stem + "-report")
    try:
        summary = analyze(run, out, cell_diameters(args), args.cov_regions)
    except (KeyError, ValueError, OSError) as exc:
        raise UsageError(f"run file '{run}': cannot be analysed: {exc}") from None
    print(json.dumps(summary, indent=2, default=float) if args.json else f"wrote {out}/report.md and report.html")
    if not summary["complete"]:
        print(f"mixerlab analyze: warning: {run}: {summary['status']}", file=sys.stderr)
    return 0


COMMAND = Subcommand("the paper's figures and a report of one run file", add_arguments, handler)
