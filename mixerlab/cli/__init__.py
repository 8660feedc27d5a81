"""The `mixerlab` command line: one module per subcommand (run, status, analyze, reproduce, serve, sweep, bench).

Exit codes: 0 done; 1 the simulation failed (the diagnosis is printed), or a file of the run could
not be written (disk full, file-size limit: one line naming the file and the error, and what was
kept to continue from); 2 bad input (one line on stderr naming the key or path, the value and what
is allowed, and nothing written or changed), also when another process is writing the run file;
130 interrupted by Ctrl-C (SIGINT; 143 for SIGTERM): a checkpoint was written and the run file
closed cleanly, and `--resume` continues it. A second Ctrl-C stops at once without a checkpoint.
Building the parser imports no Taichi: only the subcommands that step a simulation start it.
"""
from __future__ import annotations

import argparse
import sys

from mixerlab.cli import analyze, bench, reproduce, run, serve, status, sweep
from mixerlab.engine.errors import SimulationError
from mixerlab.io.lock import RunFileLocked
from mixerlab.runner.errors import WriteError
from mixerlab.settings.errors import ConfigError, UsageError

SUBCOMMANDS = {"run": run.COMMAND, "status": status.COMMAND, "analyze": analyze.COMMAND,
               "reproduce": reproduce.COMMAND, "serve": serve.COMMAND, "sweep": sweep.COMMAND, "bench": bench.COMMAND}


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mixerlab", description="A DEM laboratory for granular mixing in high-shear mixers.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, command in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=command.help, description=command.help)
        command.add_arguments(p)
        p.set_defaults(handler=command.handler)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of `mixerlab`; returns the exit code (see the module docstring)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or a usage error already printed
        return int(exc.code or 0)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    args.argv = argv
    try:
        return args.handler(args)
    except (ConfigError, UsageError, FileExistsError, RunFileLocked) as exc:
        message = " ".join(str(exc).split())
        print(f"mixerlab {args.command}: {message}", file=sys.stderr)
        return 2
    except WriteError as exc:
        print(f"mixerlab {args.command}: {exc}", file=sys.stderr)
        return 1
    except SimulationError as exc:
        print(f"mixerlab {args.command}: simulation failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"mixerlab {args.command}: interrupted", file=sys.stderr)
        return 130

