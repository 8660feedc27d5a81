"""`mixerlab serve [PRESET] [--host H] [--port P] [--set KEY=VALUE]`: the browser lab."""
from __future__ import annotations

import argparse

from mixerlab.cli.subcommand import Subcommand
from mixerlab.settings.presets import resolve_preset


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("preset", nargs="?", default="classroom", help="preset path or shipped name (default: classroom)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=None, help="port to serve on (default: 8080, or the next free one)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")


def handler(args: argparse.Namespace) -> int:
    from mixerlab.lab.serve import serve

    serve(resolve_preset(args.preset), host=args.host, port=args.port, overrides=args.overrides)
    return 0


COMMAND = Subcommand("the browser lab: live particles, sliders, mixing curves", add_arguments, handler)
