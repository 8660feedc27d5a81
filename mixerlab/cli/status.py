"""`mixerlab status RUN.h5|DIR [...] [--json]`: where each run file (of a folder: each of its run files)
stands (finished, being written, stopped by a guard, or resumable), how far it got, how fast it steps
and how long it still needs. Reads files that are being written (SWMR); imports no Taichi."""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from mixerlab.cli.subcommand import Subcommand, existing_run_file
from mixerlab.settings.errors import UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", metavar="RUN", help="run files (.h5) written by mixerlab run, or folders of them")
    p.add_argument("--json", action="store_true", help="print one JSON object a run instead of the table")


def handler(args: argparse.Namespace) -> int:
    from mixerlab.runner.status import run_status

    paths = [existing_run_file(str(p)) for text in args.runs for p in _run_files(Path(text))]  # all checked first
    rows = []
    for path in paths:
        try:
            rows.append(run_status(path))
        except (OSError, ValueError, KeyError) as exc:
            raise UsageError(f"run file '{path}': cannot be read: {exc}") from None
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


def _run_files(path: Path) -> list[Path]:
    """path itself, or a folder's run files (its other HDF5 files are left out; a folder without any is refused)."""
    from mixerlab.io.runfile import open_run_h5

    def is_run_file(p: Path) -> bool:
        try:
            with open_run_h5(p):
                return True
        except (OSError, ValueError):
            return False

    if not path.is_dir():
        return [path]
    runs = sorted(p for p in path.glob("*.h5") if not p.name.endswith(".ckpt.h5") and is_run_file(p))
    if not runs:
        raise UsageError(f"folder '{path}' has no run files (*.h5 written by mixerlab run)")
    return runs


def _number(value: float, spec: str, unit: str = "") -> str:
    return f"{value:{spec}}{unit}" if math.isfinite(value) else "-"


def _duration(seconds: float) -> str:
    """h:mm:ss, or '-' when unknown."""
    if not math.isfinite(seconds):
        return "-"
    s = round(seconds)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


COMMAND = Subcommand("where run files stand: progress, steps/s and the time still needed", add_arguments, handler)
