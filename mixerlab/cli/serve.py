"""`mixerlab serve [PRESET] [--host H] [--port P] [--set KEY=VALUE] [--teacher-token auto|FILE] [--presets DIR]`:
the browser lab, for one person on this machine or, with a teacher token, for a class."""
from __future__ import annotations

import argparse

from mixerlab.cli.subcommand import Subcommand
from mixerlab.settings.errors import UsageError
from mixerlab.settings.presets import resolve_preset


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("preset", nargs="?", default="classroom", help="preset path or shipped name (default: classroom)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=None, help="port to serve on (default: 8080, or the next free one)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--teacher-token", metavar="auto|FILE",
                   help="classroom mode: only the page opened with the teacher's URL (printed once) moves the "
                        "controls; auto makes a token, FILE holds one on its first line (needed beyond 127.0.0.1)")
    p.add_argument("--presets", metavar="DIR", help="a folder of presets the page offers besides the shipped ones")
    p.add_argument("--max-clients", type=int, default=40, metavar="N", help="pages connected at once (default 40)")
    p.add_argument("--rebuilds-per-minute", type=int, default=4, metavar="N", help="rebuilds allowed a minute (default 4)")


def handler(args: argparse.Namespace) -> int:
    from mixerlab.lab.classroom import Classroom, check_host, read_token
    from mixerlab.lab.serve import serve

    for flag, value in (("--max-clients", args.max_clients), ("--rebuilds-per-minute", args.rebuilds_per_minute)):
        if value < 1:
            raise UsageError(f"{flag} {value}: must be a whole number >= 1")
    token = read_token(args.teacher_token) if args.teacher_token is not None else None
    check_host(args.host, token)
    classroom = Classroom(token, max_clients=args.max_clients, rebuilds_per_minute=args.rebuilds_per_minute)
    serve(resolve_preset(args.preset), host=args.host, port=args.port, overrides=args.overrides,
          classroom=classroom, presets_dir=args.presets)
    return 0


COMMAND = Subcommand("the browser lab: live particles, sliders, mixing curves", add_arguments, handler)
