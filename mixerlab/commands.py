"""The `mixerlab analyze`, `reproduce`, `serve`, `sweep` and `bench` subcommands (registered by cli.py)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import sweep
from .cli import PRESET_DIR, Subcommand, UsageError, main, resolve_preset


def _run_file(text: str) -> Path:
    """The path of an existing HDF5 file; anything else is a one-line UsageError."""
    import h5py

    path = Path(text)
    if not path.is_file():
        raise UsageError(f"run file '{text}' not found (give the .h5 written by mixerlab run)")
    if not h5py.is_hdf5(path):
        hint = "; a .toml preset is run with `mixerlab run`" if path.suffix == ".toml" else ""
        raise UsageError(f"run file '{text}' is not an HDF5 file (give the .h5 written by mixerlab run{hint})")
    return path


def _add_analyze(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run file (.h5) written by mixerlab run")
    p.add_argument("--out", type=Path, default=None, help="folder for the figures and report (default RUN-report/)")
    p.add_argument("--json", action="store_true", help="print the summary numbers as JSON")
    _add_grid(p)


def _add_grid(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cell-diameters", type=float, default=3.5, metavar="D",
                   help="CoV grid cell size in mean particle diameters (default 3.5; the paper does not give its own)")


def _cell_diameters(args: argparse.Namespace) -> float:
    if not args.cell_diameters > 0:
        raise UsageError(f"--cell-diameters = {args.cell_diameters}: must be a number > 0 (mean particle diameters)")
    return args.cell_diameters


def analyze_command(args: argparse.Namespace) -> int:
    from .reproduce import analyze

    run = _run_file(args.run)
    out = args.out or run.with_name(run.stem + "-report")
    try:
        summary = analyze(run, out, _cell_diameters(args))
    except (KeyError, ValueError, OSError) as exc:
        raise UsageError(f"run file '{run}': cannot be analysed: {exc}") from None
    print(json.dumps(summary, indent=2, default=float) if args.json else f"wrote {out}/report.md and report.html")
    if not summary["complete"]:
        print(f"mixerlab analyze: warning: {run}: {summary['status']}", file=sys.stderr)
    return 0


def _add_reproduce(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fidelity", choices=("fast", "mid", "paper"), default="fast")
    p.add_argument("--runs", type=Path, default=Path("runs"), help="folder of the run files (reused when complete)")
    p.add_argument("--out", type=Path, default=None, help="report folder (default reports/FIDELITY)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="passed to each run, e.g. --set numerics.threads=1")
    p.add_argument("--bed-cache", type=Path, default=None, metavar="DIR", help="passed to each run")
    _add_grid(p)
    p.add_argument("--quiet", action="store_true")


def reproduce_command(args: argparse.Namespace) -> int:
    """Run (or reuse) the blade and disc cases, then write the comparison report."""
    from .reproduce import IMPELLERS, run_is_complete, write_report
    from .report import analyze_run

    cell = _cell_diameters(args)
    analyses = []
    for impeller in IMPELLERS:
        preset = f"{args.fidelity}-{impeller}-quadrants"
        run = args.runs / f"{preset}.h5"
        if not run_is_complete(run):
            checkpoint = run.with_suffix(".ckpt.h5")
            resume = ["--resume"] if run.exists() and checkpoint.exists() else []
            if run.exists() and not resume:
                raise UsageError(f"'{run}' is incomplete and has no checkpoint: remove it or run it with --overwrite")
            passed = [a for item in args.overrides for a in ("--set", item)]
            passed += ["--bed-cache", str(args.bed_cache)] if args.bed_cache else []
            code = main(["run", str(PRESET_DIR / f"{preset}.toml"), "--out", str(run), *resume, *passed,
                         *(["--quiet"] if args.quiet else [])])
            if code:
                return code
        analyses.append(analyze_run(run, cell))
    out = args.out or Path("reports") / args.fidelity
    write_report(analyses, out, f"Sinnott & Cleary (2003) reproduced by MixerLab ({args.fidelity} fidelity)")
    print(f"wrote {out}/report.md, report.html and summary.json")
    return 0


def _add_serve(p: argparse.ArgumentParser) -> None:
    p.add_argument("preset", nargs="?", default="classroom", help="preset path or shipped name (default: classroom)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=None, help="port to serve on (default: 8080, or the next free one)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")


def serve_command(args: argparse.Namespace) -> int:
    from .serve import serve

    serve(resolve_preset(args.preset), host=args.host, port=args.port, overrides=args.overrides)
    return 0


def _add_bench(p: argparse.ArgumentParser) -> None:
    from .accuracy import add_arguments

    p.add_argument("what", choices=("accuracy",), help="accuracy: speed against error over seed ensembles on Dask")
    add_arguments(p)


def bench_command(args: argparse.Namespace) -> int:
    from .accuracy import command

    return command(args)


SUBCOMMANDS = {
    "analyze": Subcommand("the paper's figures and a report of one run file", _add_analyze, analyze_command),
    "reproduce": Subcommand("run the paper's cases and compare with its results", _add_reproduce, reproduce_command),
    "serve": Subcommand("the browser lab: live particles, sliders, mixing curves", _add_serve, serve_command),
    "sweep": Subcommand("sweeps and seed ensembles of runs on Dask, with error bars", sweep.add_arguments,
                        sweep.command),
    "bench": Subcommand("benchmarks that print tables (accuracy: speed against error)", _add_bench, bench_command),
}
