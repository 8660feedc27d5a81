"""Subcommand: what each `mixerlab NAME` module registers."""
from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Subcommand:
    """One `mixerlab NAME`: help line, argument definitions, and handler(args) -> exit code."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    handler: Callable[[argparse.Namespace], int]
