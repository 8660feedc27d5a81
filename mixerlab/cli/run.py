"""`mixerlab run PRESET [--set section.key=value ...] [--out RUN.h5] [--resume] [--overwrite] [--quiet]`."""
from __future__ import annotations

import argparse
from pathlib import Path

from mixerlab.cli.subcommand import Subcommand
from mixerlab.io.bedcache import DEFAULT_DIRECTORY


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("preset", help="preset TOML file, or a shipped preset's name (e.g. smoke)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a setting, e.g. --set impeller.rpm=60 (repeatable)")
    p.add_argument("--out", type=Path, metavar="RUN.h5",
                   help="run file (default: output.path, else runs/<preset name>.h5)")
    p.add_argument("--resume", action="store_true", help="continue the run from RUN.ckpt.h5")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run file and checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress bar or messages")
    p.add_argument("--bed-cache", type=Path, default=DEFAULT_DIRECTORY, metavar="DIR",
                   help=f"settled-bed cache directory (default: {DEFAULT_DIRECTORY})")
    p.add_argument("--no-bed-cache", action="store_true", help="settle the bed even if a cached one exists")


def handler(args: argparse.Namespace) -> int:
    from mixerlab.runner.run import RunRequest, run

    return run(RunRequest(args.preset, tuple(args.set), args.out, args.resume, args.overwrite, args.quiet,
                          None if args.no_bed_cache else args.bed_cache, tuple(args.argv)))


COMMAND = Subcommand("run a preset's whole protocol headless into an HDF5 run file", add_arguments, handler)
