"""`mixerlab serve [PRESET] [--host H] [--port P] [--set KEY=VALUE] [--teacher-token auto|FILE] [--presets DIR]`:
the browser lab, for one person on this machine or, with a teacher token, for a class;
`mixerlab serve --replay RUN.h5 [RUN2.h5]` replays recorded runs instead (two side by side, one clock)."""
from __future__ import annotations

import argparse

from mixerlab.cli.subcommand import Subcommand, existing_run_file
from mixerlab.settings.errors import UsageError
from mixerlab.settings.presets import resolve_preset

MAX_REPLAYED = 2


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("preset", nargs="?", default=None, help="preset path or shipped name (default: classroom)")
    p.add_argument("--replay", nargs="+", metavar="RUN.h5",
                   help="replay a run file written by mixerlab run, or two side by side on one clock (e.g. the "
                        "blade and the disc), instead of simulating")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=None, help="port to serve on (default: 8080, or the next free one)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--teacher-token", metavar="auto|FILE",
                   help="classroom mode: only the page opened with the teacher's URL (printed once) moves the "
                        "controls; auto makes a token, FILE holds one on its first line (needed beyond 127.0.0.1)")
    p.add_argument("--presets", metavar="DIR", help="a folder of presets the page offers besides the shipped ones")
    p.add_argument("--max-clients", type=int, default=40, metavar="N", help="pages connected at once (default 40)")
    p.add_argument("--rebuilds-per-minute", type=int, default=4, metavar="N", help="rebuilds allowed a minute (default 4)")


def replayed_files(args: argparse.Namespace) -> list:
    """The run files of --replay (one or two existing HDF5 files); what a replay cannot take is a UsageError."""
    if len(args.replay) > MAX_REPLAYED:
        raise UsageError(f"--replay takes one run file, or two to show side by side, not {len(args.replay)}")
    for given, flag in ((args.preset, "preset"), (args.overrides, "--set"), (args.presets, "--presets")):
        if given:
            raise UsageError(f"--replay plays the recorded runs as they were recorded: give no {flag} with it")
    return [existing_run_file(path) for path in args.replay]


def handler(args: argparse.Namespace) -> int:
    from mixerlab.lab.classroom import Classroom, check_host, read_token
    from mixerlab.lab.serve import serve, serve_replay

    for flag, value in (("--max-clients", args.max_clients), ("--rebuilds-per-minute", args.rebuilds_per_minute)):
        if value < 1:
            raise UsageError(f"{flag} {value}: must be a whole number >= 1")
    runs = replayed_files(args) if args.replay is not None else None
    token = read_token(args.teacher_token) if args.teacher_token is not None else None
    check_host(args.host, token)
    classroom = Classroom(token, max_clients=args.max_clients, rebuilds_per_minute=args.rebuilds_per_minute)
    if runs is not None:
        serve_replay(runs, host=args.host, port=args.port, classroom=classroom)
    else:
        serve(resolve_preset(args.preset or "classroom"), host=args.host, port=args.port, overrides=args.overrides,
              classroom=classroom, presets_dir=args.presets)
    return 0


COMMAND = Subcommand("the browser lab: live particles, sliders, mixing curves; or a recorded run replayed",
                     add_arguments, handler)
