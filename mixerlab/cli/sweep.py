"""`mixerlab sweep SWEEP.toml [--scheduler ADDRESS] [--workers N] [--out DIR]`: sweeps and seed ensembles on Dask."""
from __future__ import annotations

import argparse

from mixerlab.cli.subcommand import Subcommand
from mixerlab.settings.errors import UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mixerlab.studies.sweep import add_arguments as add

    add(p)


def require_dask() -> None:
    """UsageError (one line, exit 2) naming what to install when Dask, the extra `mixerlab[sweep]`, is missing."""
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        raise UsageError("needs Dask: pip install 'mixerlab[sweep]'") from None


def handler(args: argparse.Namespace) -> int:
    from mixerlab.studies.sweep import command

    require_dask()
    return command(args)


COMMAND = Subcommand("sweeps and seed ensembles of runs on Dask, with error bars", add_arguments, handler)
