"""`mixerlab sweep SWEEP.toml [--scheduler ADDRESS] [--workers N] [--out DIR]`: sweeps and seed ensembles on Dask."""
from __future__ import annotations

import argparse

from mixerlab.cli.subcommand import Subcommand


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mixerlab.studies.sweep import add_arguments as add

    add(p)


def handler(args: argparse.Namespace) -> int:
    from mixerlab.studies.sweep import command

    return command(args)


COMMAND = Subcommand("sweeps and seed ensembles of runs on Dask, with error bars", add_arguments, handler)
