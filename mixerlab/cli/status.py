"""`mixerlab status RUN.h5 [RUN.h5 ...] [--json]`: where each run file stands (finished, being written,
stopped by a guard, or resumable), how far it got, how fast it steps and how long it still needs.
Reads files that are being written (SWMR); imports no Taichi."""
from __future__ import annotations

import argparse
import json
import math

from mixerlab.cli.analyze import _run_file
from mixerlab.cli.subcommand import Subcommand


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", metavar="RUN", help="run files (.h5) written by mixerlab run")
    p.add_argument("--json", action="store_true", help="print one JSON object a run instead of the table")


def handler(args: argparse.Namespace) -> int:
    from mixerlab.runner.status import run_status

    paths = [_run_file(text) for text in args.runs]  # every path checked before anything is read
    rows = [run_status(path) for path in paths]
    if args.json:
        print(json.dumps([r.to_dict() for r in rows], indent=1, default=float))
        return 0
    print("| run | state | stage | t [s] | done | steps/s | particle-steps/s | still needs |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r.path} | {r.state} | {r.stage} | {r.t_s:.3f} of {r.end_s:.3f} | {r.percent_done:.1f} % | "
              f"{_number(r.steps_per_s, '.1f')} | {_number(r.particle_steps_per_s / 1e6, '.2f', ' M')} | "
              f"{_duration(r.remaining_s)} |")
    for r in rows:
        print(f"{r.path}: {r.state}, {r.detail}")
    return 0


def _number(value: float, spec: str, unit: str = "") -> str:
    return f"{value:{spec}}{unit}" if math.isfinite(value) else "-"


def _duration(seconds: float) -> str:
    """h:mm:ss, or '-' when unknown."""
    if not math.isfinite(seconds):
        return "-"
    s = round(seconds)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


COMMAND = Subcommand("where run files stand: progress, steps/s and the time still needed", add_arguments, handler)
