"""The `mixerlab` command line.

    mixerlab run PRESET [--set section.key=value ...] [--out RUN.h5] [--resume] [--overwrite] [--quiet]

Subcommands are registered in SUBCOMMANDS (name -> help, arguments, handler); `run` lives here,
`analyze`, `reproduce`, `serve` and `bench` are added there by their own modules.

Exit codes: 0 done; 1 the simulation failed (the diagnosis is printed), or a file of the run could
not be written (disk full, file-size limit: one line naming the file and the error, and what was
kept to continue from); 2 bad input (one line on stderr naming the key or path, the value and what
is allowed, and nothing written or changed), also when another process is writing the run file;
130 interrupted by Ctrl-C (SIGINT; 143 for SIGTERM): a checkpoint was written and the run file
closed cleanly, and `--resume` continues it. A second Ctrl-C stops at once without a checkpoint.

A run (fresh, --overwrite or --resume) holds an exclusive lock on `.RUN.h5.lock` beside its run file
for its whole life, taken before anything is replaced; the lock of a dead process is taken over.
Once locked, a run removes the hidden temporaries a killed run left (`.RUN.ckpt.h5.*.tmp` of a
checkpoint, `.RUN.h5.*.tmp` of a rebuild), not those of other runs.
`--resume` continues from the checkpoint also when HDF5 will not reopen the run file (e.g. one
truncated by a full disk): it rebuilds the run file from its readable frames up to the checkpoint
and says so (with how many frames before the checkpoint were lost, if any; the run file then has a
gap there). A run file of which nothing can be read cannot be rebuilt, since the checkpoint holds
only the state to continue from: `--resume` says so, and the run has to start again with --overwrite.
A settled bed that cannot be written to the bed cache is a warning; the run goes on.
"""
from __future__ import annotations

import argparse
import errno
import math
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from . import bedcache
from .budget import check_disk, check_memory
from .config import Config, ConfigError
from .fill import particle_count
from .io import (RunFileLocked, RunLock, RunWriter, load_checkpoint, rebuild_run, run_provenance, save_checkpoint,
                 temporaries, write_xdmf)
from .protocol import OBSERVABLES, STAGES, Protocol
from .provenance import provenance, run_fingerprint
from .simulator import SimulationError, Simulator

PRESET_DIR = Path(__file__).resolve().parent.parent / "presets"
CHUNK_PARTICLE_STEPS = 2_000_000  # about 0.4 s of stepping on two cores between two looks at the clock


class UsageError(Exception):
    """Bad command-line input found by the CLI itself; the message is one line."""


class WriteError(Exception):
    """A file of the run could not be written (disk full, file-size limit, I/O error); one line."""

    def __init__(self, path: Path, exc: BaseException):
        found = re.search(r"errno = (\d+)", str(exc))  # h5py puts it in the message of a RuntimeError
        self.errno = getattr(exc, "errno", None) or (int(found.group(1)) if found else None)
        reason = f"[Errno {self.errno}] {os.strerror(self.errno)}" if self.errno else " ".join(str(exc).split())
        super().__init__(f"cannot write '{path}': {reason}")


@contextmanager
def _writing(path: Path) -> Iterator[None]:
    """Turn an OSError or HDF5 error raised inside the block into a WriteError naming path."""
    try:
        yield
    except (OSError, RuntimeError) as exc:
        raise WriteError(path, exc) from exc


@dataclass(frozen=True)
class Subcommand:
    """One `mixerlab NAME`: help line, argument definitions, and handler(args) -> exit code."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    handler: Callable[[argparse.Namespace], int]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


# ----- mixerlab run --------------------------------------------------------------------------
@dataclass(frozen=True)
class RunPaths:
    """A run file RUN.h5 and its companions RUN.ckpt.h5 (checkpoint) and RUN.xdmf (ParaView)."""

    run: Path
    checkpoint: Path
    xdmf: Path

    @classmethod
    def for_run(cls, run: Path) -> "RunPaths":
        return cls(run, run.with_suffix(".ckpt.h5"), run.with_suffix(".xdmf"))


def resolve_preset(text: str) -> Path:
    """A preset path, or the name of a shipped preset (`smoke` for presets/smoke.toml)."""
    path = Path(text)
    if path.is_file():
        return path
    named = PRESET_DIR / f"{text}.toml"
    if path.suffix != ".toml" and named.is_file():
        return named
    shipped = ", ".join(sorted(p.stem for p in PRESET_DIR.glob("*.toml")))
    raise UsageError(f"preset: file '{text}' not found (give a .toml path or a shipped preset: {shipped})")


def _add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("preset", help="preset TOML file, or a shipped preset's name (e.g. smoke)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a setting, e.g. --set impeller.rpm=60 (repeatable)")
    p.add_argument("--out", type=Path, metavar="RUN.h5",
                   help="run file (default: output.path, else runs/<preset name>.h5)")
    p.add_argument("--resume", action="store_true", help="continue the run from RUN.ckpt.h5")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run file and checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress bar or messages")
    p.add_argument("--bed-cache", type=Path, default=bedcache.DEFAULT_DIRECTORY, metavar="DIR",
                   help=f"settled-bed cache directory (default: {bedcache.DEFAULT_DIRECTORY})")
    p.add_argument("--no-bed-cache", action="store_true", help="settle the bed even if a cached one exists")


def _check_fresh(paths: RunPaths, overwrite: bool) -> None:
    for path in (paths.run, paths.checkpoint):
        if path.exists() and not overwrite:
            raise FileExistsError(f"'{path}' already exists; pass --overwrite to replace it or --resume to continue it")


def _resume_point(paths: RunPaths, config: Config) -> tuple[dict, dict]:
    """The checkpoint (arrays, meta) to resume, after checking that it and the run file belong to config."""
    if not paths.checkpoint.is_file():
        raise UsageError(f"--resume: checkpoint '{paths.checkpoint}' not found; start the run without --resume")
    try:
        arrays, meta = load_checkpoint(paths.checkpoint)
    except (OSError, ValueError, KeyError) as exc:
        raise UsageError(f"--resume: cannot read the checkpoint '{paths.checkpoint}': {exc}; "
                         f"start the run again with --overwrite") from None
    try:
        run_print = run_provenance(paths.run).get("config_fingerprint")
    except (OSError, RuntimeError, ValueError, KeyError) as exc:
        raise _unreadable(paths, meta, exc) from None
    want = run_fingerprint(config)
    for path, got in ((paths.checkpoint, meta.get("fingerprint")), (paths.run, run_print)):
        if got != want:
            raise UsageError(f"--resume: '{path}' is a resume file from another preset or settings (fingerprint "
                             f"{got}, expected {want} for '{config.name}' with these --set values)")
    return arrays, meta


class _StopRequest:
    """Turns SIGINT/SIGTERM into a request honoured between chunks; a second signal acts at once."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __enter__(self) -> "_StopRequest":
        self.signum = 0
        self._previous = {}
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def _handle(self, signum, _frame) -> None:
        self.signum = signum
        self._restore()

    def _restore(self) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)

    def __exit__(self, *exc) -> None:
        self._restore()


class _Run:
    """One `mixerlab run`: the protocol, its run file, checkpoints, the bed cache and the progress bar."""

    def __init__(self, protocol: Protocol, paths: RunPaths, writer: RunWriter, quiet: bool):
        self.protocol, self.paths, self.writer = protocol, paths, writer
        self.config, self.sim = protocol.config, protocol.sim
        self.fingerprint = run_fingerprint(self.config)
        self.quiet = quiet
        self.bar = tqdm(total=protocol.schedule.run_end, initial=self.sim.steps, unit="step", disable=quiet,
                        dynamic_ncols=True, file=sys.stderr)

    def log(self, message: str) -> None:
        if not self.quiet:
            tqdm.write(message, file=sys.stderr)

    def frame(self, observables: dict | None = None) -> dict:
        """Write a frame of the current state (observables measured unless given); return them."""
        frame = self.sim.frame()
        obs = self.protocol.observables(frame) if observables is None else observables
        with _writing(self.paths.run):
            self.writer.write_frame(frame, obs)
        if frame.step == self.protocol.schedule.settle_end and frame.step > 0:
            target = self.config.particles.bed_depth_m
            self.log(f"settled bed: depth {1e3 * obs['bed_depth_m']:.2f} mm (target {1e3 * target:.2f} mm), "
                     f"solids fraction {obs['solids_fraction']:.3f}")
        return obs

    def checkpoint(self) -> None:
        """Atomic checkpoint of the full state, stage and labels; refresh the XDMF sidecar."""
        arrays, state = self.sim.save_state()
        with _writing(self.paths.checkpoint):
            save_checkpoint(self.paths.checkpoint, arrays, {"fingerprint": self.fingerprint, "state": state,
                                                            "stage": STAGES[self.protocol.stage],
                                                            "frames": self.writer.n_frames})
        with _writing(self.paths.xdmf):
            write_xdmf(self.paths.run, self.paths.xdmf)

    def save_bed(self, directory: Path, observables: dict) -> None:
        """Cache the settled bed; one that cannot be written is only a warning, the run goes on."""
        try:
            bedcache.save_bed(directory, self.config, self.sim, observables)
        except OSError as exc:
            error = WriteError(bedcache.bed_path(directory, self.config), exc)
            tqdm.write(f"mixerlab run: {error}; going on without caching the settled bed", file=sys.stderr)

    def start(self, bed: bedcache.SettledBed | None) -> None:
        """Step 0 of a fresh run: the fill frame, then the cached settled bed if there is one."""
        self.protocol.begin()
        self.frame()
        if bed is not None:
            bed.restore(self.sim)
            self.frame(bed.observables)
            self.bar.update(self.sim.steps - self.bar.n)

    def go(self, stop: _StopRequest, bed_cache: Path | None) -> int:
        """Step to the end of the protocol (or to a stop request); return the exit code."""
        sim, sch = self.sim, self.protocol.schedule
        chunk = min(500, max(10, CHUNK_PARTICLE_STEPS // sim.scene.n))
        t_end = sch.run_end * sch.dt
        checkpointed = sim.steps
        while not self.protocol.done:
            step = self.protocol.advance(chunk)
            if sch.is_frame(step):
                obs = self.frame()
                if step == sch.settle_end and bed_cache is not None:
                    self.save_bed(bed_cache, obs)
            if sch.is_checkpoint(step):
                self.checkpoint()
                checkpointed = step
            self.bar.set_description_str(STAGES[self.protocol.stage], refresh=False)
            self.bar.set_postfix_str(f"t={sim.t:.3f}/{t_end:.3f} s", refresh=False)
            self.bar.update(step - self.bar.n)
            if stop.signum:
                if checkpointed != step:
                    self.checkpoint()
                self.log(f"stopped at t = {sim.t:.4f} s (step {step}); continue with --resume")
                return 128 + stop.signum
        return 0

    def close(self) -> None:
        """Close the progress bar and the run file."""
        self.bar.close()
        with _writing(self.paths.run):
            self.writer.close()


def _setup(args: argparse.Namespace) -> tuple[Config, RunPaths]:
    """The config and the run's paths; raises on bad input."""
    preset = resolve_preset(args.preset)
    config = Config.from_toml(preset, args.set)
    paths = RunPaths.for_run(args.out or Path(config.output.path or f"runs/{config.name}.h5"))
    if args.resume and args.overwrite:
        raise UsageError("--resume and --overwrite exclude each other: resume a run or replace it")
    if paths.run.suffix != ".h5":
        raise UsageError(f"--out '{paths.run}': a run file name must end in .h5")
    if paths.run.is_dir():
        raise UsageError(f"--out '{paths.run}' is a directory; give a file name ending in .h5")
    if args.resume and not paths.run.is_file():
        raise UsageError(f"--resume: run file '{paths.run}' not found; start the run without --resume")
    n = particle_count(config)
    check_memory(config, n)
    if not args.resume:
        frames = math.ceil(config.protocol.duration_s(config.impeller.rpm) / config.output.frame_interval_s) + 1
        check_disk(paths.run, n, frames)
    return config, paths


def _create_writer(args: argparse.Namespace, protocol: Protocol, paths: RunPaths,
                   bed: bedcache.SettledBed | None) -> RunWriter:
    """A new run file (replacing an old one and its checkpoint only with --overwrite)."""
    config = protocol.config
    paths.checkpoint.unlink(missing_ok=True)  # only there with --overwrite
    cached = "off" if args.no_bed_cache else "miss" if bed is None else "hit"
    prov = provenance(config, ["mixerlab", *args.argv]) | {"bed_cache": cached}
    with _writing(paths.run):
        return RunWriter(paths.run, radius=protocol.sim.scene.radius, parameters=config.to_dict(),
                         provenance=prov, observables=OBSERVABLES, overwrite=args.overwrite)


def _unreadable(paths: RunPaths, meta: dict, exc: Exception) -> UsageError:
    """The one-line refusal to resume a run file of which nothing can be read."""
    return UsageError(f"--resume: cannot read the run file '{paths.run}' ({exc}), so its frames are lost, and the "
                      f"checkpoint (the state at t = {meta['state']['t']:.3f} s) cannot give them back; "
                      f"start the run again with --overwrite")


def _reopen_writer(paths: RunPaths, meta: dict) -> RunWriter:
    """The run file reopened after the checkpoint's step, rebuilt first from its readable frames if
    HDF5 will not reopen it (e.g. truncated by a full disk); says what a rebuild lost."""
    step = meta["state"]["steps"]
    try:
        return RunWriter.append_to(paths.run, after_step=step)
    except (OSError, RuntimeError, ValueError) as exc:
        reason = " ".join(str(exc).split())
    try:
        with _writing(paths.run):
            kept = rebuild_run(paths.run, after_step=step)
    except ValueError as exc:
        raise _unreadable(paths, meta, exc) from None
    lost = meta["frames"] - kept
    left_out = f"; {lost} of the {meta['frames']} frames up to it could not be read and are left out" if lost else ""
    print(f"mixerlab run: '{paths.run}' could not be reopened ({reason}); rebuilt it from its {kept} readable "
          f"frames up to the checkpoint at t = {meta['state']['t']:.3f} s{left_out}", file=sys.stderr)
    with _writing(paths.run):
        return RunWriter.append_to(paths.run, after_step=step)


def _kept(paths: RunPaths, code: int | None) -> str:
    """What a run stopped by a write failure leaves to continue from, and how."""
    when = "once there is room" if code in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT) else "once that is fixed"
    try:
        t = load_checkpoint(paths.checkpoint)[1]["state"]["t"]
    except (OSError, ValueError, KeyError):
        return f"no checkpoint to continue from (start the run again with --overwrite {when})"
    return f"the checkpoint {paths.checkpoint} at t = {t:.3f} s (continue with --resume {when})"


def run_command(args: argparse.Namespace) -> int:
    """`mixerlab run`: validate everything, lock the run file, then run the protocol into it."""
    config, paths = _setup(args)
    try:
        with ExitStack() as stack:
            lock = RunLock(paths.run)
            with _writing(lock.path):
                paths.run.parent.mkdir(parents=True, exist_ok=True)
                stack.enter_context(lock)
            resume = _resume_point(paths, config) if args.resume else None
            if not args.resume:
                _check_fresh(paths, args.overwrite)
            for tmp in temporaries(paths.checkpoint) + temporaries(paths.run):
                tmp.unlink(missing_ok=True)
            return _execute(args, config, paths, resume)
    except WriteError as exc:
        exc.args = (f"{exc}; kept: {_kept(paths, exc.errno)}",)
        raise


def _execute(args: argparse.Namespace, config: Config, paths: RunPaths, resume: tuple[dict, dict] | None) -> int:
    """Run the protocol (from the checkpoint resume, if given) into the run file; the exit code."""
    protocol = Protocol(config, Simulator(config))
    sim = protocol.sim
    bed_cache = None if args.no_bed_cache else args.bed_cache
    wall = time.perf_counter()
    if resume is not None:
        arrays, meta = resume
        sim.load_state(arrays, meta["state"])
        writer = _reopen_writer(paths, meta)
    else:
        bed = bedcache.load_bed(bed_cache, config) if bed_cache and protocol.schedule.settle_end > 0 else None
        writer = _create_writer(args, protocol, paths, bed)
    run = _Run(protocol, paths, writer, args.quiet)
    start_step = sim.steps
    try:
        with _StopRequest() as stop:
            if resume is None:
                run.start(bed)
            code = run.go(stop, bed_cache)
    except SimulationError as exc:
        kept = f"{paths.run} keeps {writer.n_frames} good frames"
        if paths.checkpoint.exists():
            kept += f" and {paths.checkpoint} the last checkpoint (continue with --resume, e.g. with a wider guard)"
        raise SimulationError(f"{exc}. {kept}") from None
    finally:
        run.close()
    with _writing(paths.xdmf):
        write_xdmf(paths.run, paths.xdmf)
    if code == 0:
        run.log(f"wrote {paths.run}: {writer.n_frames} frames to t = {sim.t:.4f} s, "
                f"{sim.steps - start_step} steps in {time.perf_counter() - wall:.1f} s")
    return code


SUBCOMMANDS: dict[str, Subcommand] = {
    "run": Subcommand("run a preset's whole protocol headless into an HDF5 run file", _add_run_arguments,
                      run_command),
}


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mixerlab", description="A DEM laboratory for granular mixing in high-shear mixers.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    from .commands import SUBCOMMANDS as more  # analyze, reproduce, serve, bench (they import this module)

    for name, command in {**SUBCOMMANDS, **more}.items():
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


if __name__ == "__main__":
    sys.exit(main())
