"""Subcommand: what each `mixerlab NAME` module registers; existing_run_file, the check of a RUN argument."""
from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mixerlab.settings.errors import UsageError


@dataclass(frozen=True)
class Subcommand:
    """One `mixerlab NAME`: help line, argument definitions, and handler(args) -> exit code."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    handler: Callable[[argparse.Namespace], int]


def existing_run_file(text: str) -> Path:
    """The path of an existing HDF5 file; anything else is a one-line UsageError."""
    import h5py

    path = Path(text)
    if not path.is_file():
        raise UsageError(f"run file '{text}' not found (give the .h5 written by mixerlab run)")
    if not h5py.is_hdf5(path):
        hint = "; a .toml preset is run with `mixerlab run`" if path.suffix == ".toml" else ""
        raise UsageError(f"run file '{text}' is not an HDF5 file (give the .h5 written by mixerlab run{hint})")
    return path
