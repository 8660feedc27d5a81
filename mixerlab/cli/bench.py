"""`mixerlab bench accuracy`: speed against error over seed ensembles (docs/ACCURACY.md)."""
from __future__ import annotations

import argparse

from mixerlab.cli.subcommand import Subcommand
from mixerlab.cli.sweep import require_dask


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mixerlab.studies.accuracy import add_arguments

    p.add_argument("what", choices=("accuracy",), help="accuracy: speed against error over seed ensembles on Dask")
    add_arguments(p)


def handler(args: argparse.Namespace) -> int:
    from mixerlab.studies.accuracy import command

    require_dask()  # it runs sweeps
    return command(args)


COMMAND = Subcommand("benchmarks that print tables (accuracy: speed against error)", add_arguments, handler)
