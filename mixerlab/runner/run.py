"""One headless run of a preset's whole protocol into a run file (`mixerlab run`).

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
SIGINT/SIGTERM checkpoint between chunks and stop (exit 128 + signal); a second signal acts at once.
"""
from __future__ import annotations

import errno
import math
import os
import signal
import sys
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from mixerlab.engine.errors import SimulationError
from mixerlab.engine.simulator import Simulator
from mixerlab.io import (RunLock, RunWriter, load_checkpoint, mark_stopped, rebuild_run, run_parameters,
                         run_provenance, save_checkpoint, temporaries, write_xdmf)
from mixerlab.model.budget import check_disk, check_memory
from mixerlab.model.fill import particle_count
from mixerlab.protocol import OBSERVABLES, STAGES, Protocol, duration_s
from mixerlab.io import bedcache
from mixerlab.runner.errors import WriteError, writing
from mixerlab.runner.status import WALL
from mixerlab.io.provenance import provenance, run_fingerprint, settings_difference
from mixerlab.settings.config import Config
from mixerlab.settings.errors import UsageError
from mixerlab.settings.presets import resolve_preset

CHUNK_PARTICLE_STEPS = 2_000_000  # about 0.4 s of stepping on two cores between two looks at the clock


@dataclass(frozen=True)
class RunRequest:
    """What `mixerlab run` is asked: the preset (path or shipped name), `--set` overrides, the run file
    (None: output.path, else runs/NAME.h5), resume/overwrite, the bed cache directory (None: off),
    quiet, and the command line recorded in the provenance."""

    preset: str
    overrides: tuple[str, ...] = ()
    out: Path | None = None
    resume: bool = False
    overwrite: bool = False
    quiet: bool = False
    bed_cache: Path | None = bedcache.DEFAULT_DIRECTORY
    argv: tuple[str, ...] = ()


@dataclass(frozen=True)
class RunPaths:
    """A run file RUN.h5 and its companions RUN.ckpt.h5 (checkpoint) and RUN.xdmf (ParaView)."""

    run: Path
    checkpoint: Path
    xdmf: Path

    @classmethod
    def for_run(cls, run: Path) -> "RunPaths":
        return cls(run, run.with_suffix(".ckpt.h5"), run.with_suffix(".xdmf"))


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
        started = run_provenance(paths.run)
    except (OSError, RuntimeError, ValueError, KeyError) as exc:
        raise _unreadable(paths, meta, exc) from None
    want = run_fingerprint(config)
    if started.get("config_fingerprint") != want:
        raise _other_settings(paths, config, started)
    if meta.get("fingerprint") != want:
        raise UsageError(f"--resume: the checkpoint '{paths.checkpoint}' belongs to another run than '{paths.run}' "
                         f"(fingerprint {meta.get('fingerprint')}, the run file's {want}); put back its own "
                         f"checkpoint, or start the run again with --overwrite")
    return arrays, meta


def _other_settings(paths: RunPaths, config: Config, started: dict) -> UsageError:
    """The one-line refusal to resume a run (of provenance `started`) begun with other settings, naming them."""
    differ = settings_difference(run_parameters(paths.run), config) or "its mesh file or the MixerLab version"
    commit = str(started.get("git_hash", "unknown"))
    by = f"MixerLab {started.get('version', '?')}" + (f", commit {commit[:10]}" if commit != "unknown" else "")
    return UsageError(f"--resume: '{paths.run}' was started with other settings than '{config.name}' with these "
                      f"--set values: {differ}; resume it with the settings and the MixerLab that started it "
                      f"({by}), or start it again with --overwrite")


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


REST_FRACTION = 0.01  # a bed is at rest once its kinetic energy is under this fraction of weight x mean diameter


def settle_line(config: Config, scene, obs: dict) -> str:
    """The line `mixerlab run` prints at the end of the settle stage: the bed's depth against the target,
    and its solids fraction; a bed still moving (kinetic energy at least REST_FRACTION of the energy of
    its weight falling one mean particle diameter) is said to be not yet settled."""
    target = f"(target {1e3 * config.particles.bed_depth_m:.2f} mm), solids fraction {obs['solids_fraction']:.3f}"
    mass = 4.0 / 3.0 * math.pi * scene.radius ** 3 * scene.density
    drop = float(mass.sum()) * math.hypot(*scene.gravity) * 2.0 * float(scene.radius.mean())  # [J]
    if obs["kinetic_energy_J"] < REST_FRACTION * drop:
        return f"settled bed: depth {1e3 * obs['bed_depth_m']:.2f} mm {target}"
    return (f"bed after the {config.protocol.settle_s:g} s settle: depth {1e3 * obs['bed_depth_m']:.2f} mm {target}; "
            f"not yet settled: the {config.name} preset's settle stage (protocol.settle_s) is too short for the "
            f"bed to come to rest")


class _Run:
    """One `mixerlab run`: the protocol, its run file, checkpoints, the bed cache and the progress bar."""

    def __init__(self, protocol: Protocol, paths: RunPaths, writer: RunWriter, quiet: bool):
        self.protocol, self.paths, self.writer = protocol, paths, writer
        self.config, self.sim = protocol.config, protocol.sim
        self.fingerprint = run_fingerprint(self.config)
        self.quiet = quiet
        self.bar = tqdm(total=protocol.schedule.run_end, initial=self.sim.steps, unit="step", disable=quiet,
                        dynamic_ncols=True, file=sys.stderr)
        before = writer.last(WALL)  # a resumed run goes on from its last kept frame's wall time
        self.wall_zero = time.perf_counter() - (before if math.isfinite(before) else 0.0)

    def log(self, message: str) -> None:
        if not self.quiet:
            tqdm.write(message, file=sys.stderr)

    def frame(self, observables: dict | None = None) -> dict:
        """Write a frame of the current state (observables measured unless given); return them."""
        frame = self.sim.frame()
        obs = self.protocol.observables(frame) if observables is None else observables
        wall = {WALL: time.perf_counter() - self.wall_zero} if WALL in self.writer.observables else {}
        with writing(self.paths.run):
            self.writer.write_frame(frame, obs | wall)
        if frame.step == self.protocol.schedule.settle_end and frame.step > 0:
            self.log(settle_line(self.config, self.sim.scene, obs))
        return obs

    def checkpoint(self) -> None:
        """Atomic checkpoint of the full state, stage and labels; refresh the XDMF sidecar."""
        arrays, state = self.sim.save_state()
        with writing(self.paths.checkpoint):
            save_checkpoint(self.paths.checkpoint, arrays, {"fingerprint": self.fingerprint, "state": state,
                                                            "stage": STAGES[self.protocol.stage],
                                                            "frames": self.writer.n_frames})
        with writing(self.paths.xdmf):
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
        with writing(self.paths.run):
            self.writer.close()


def _setup(req: RunRequest) -> tuple[Config, RunPaths]:
    """The config and the run's paths; raises on bad input."""
    preset = resolve_preset(req.preset)
    config = Config.from_toml(preset, req.overrides)
    paths = RunPaths.for_run(req.out or Path(config.output.path or f"runs/{config.name}.h5"))
    if req.resume and req.overwrite:
        raise UsageError("--resume and --overwrite exclude each other: resume a run or replace it")
    if paths.run.suffix != ".h5":
        raise UsageError(f"--out '{paths.run}': a run file name must end in .h5")
    if paths.run.is_dir():
        raise UsageError(f"--out '{paths.run}' is a directory; give a file name ending in .h5")
    _check_folder(paths.run)
    if req.resume and not paths.run.is_file():
        raise UsageError(f"--resume: run file '{paths.run}' not found; start the run without --resume")
    n = particle_count(config)
    check_memory(config, n)
    if not req.resume:
        frames = math.ceil(duration_s(config) / config.output.frame_interval_s) + 1
        check_disk(paths.run, n, frames)
    return config, paths


def _check_folder(run: Path) -> None:
    """UsageError if the run file's folder is not a folder and cannot be made (it, or a folder above it,
    is a file); a folder that does not exist yet is made when the run starts."""
    for folder in (run.parent, *run.parent.parents):
        if folder.is_dir():
            return
        if os.path.lexists(folder):
            what = "a file" if folder.is_file() else "not a folder"
            where = (f"its folder '{folder}' is {what}" if folder == run.parent
                     else f"its folder '{run.parent}' cannot be made: '{folder}' is {what}")
            raise UsageError(f"--out '{run}': {where}; give a run file in a folder, or in one that can be made")


def _create_writer(req: RunRequest, protocol: Protocol, paths: RunPaths,
                   bed: bedcache.SettledBed | None) -> RunWriter:
    """A new run file (replacing an old one and its checkpoint only with --overwrite)."""
    config = protocol.config
    paths.checkpoint.unlink(missing_ok=True)  # only there with --overwrite
    cached = "off" if req.bed_cache is None else "miss" if bed is None else "hit"
    prov = provenance(config, ["mixerlab", *req.argv]) | {"bed_cache": cached}
    with writing(paths.run):
        return RunWriter(paths.run, radius=protocol.sim.scene.radius, parameters=config.to_dict(),
                         provenance=prov, observables=(*OBSERVABLES, WALL), overwrite=req.overwrite)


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
        with writing(paths.run):
            kept = rebuild_run(paths.run, after_step=step)
    except ValueError as exc:
        raise _unreadable(paths, meta, exc) from None
    lost = meta["frames"] - kept
    left_out = f"; {lost} of the {meta['frames']} frames up to it could not be read and are left out" if lost else ""
    print(f"mixerlab run: '{paths.run}' could not be reopened ({reason}); rebuilt it from its {kept} readable "
          f"frames up to the checkpoint at t = {meta['state']['t']:.3f} s{left_out}", file=sys.stderr)
    with writing(paths.run):
        return RunWriter.append_to(paths.run, after_step=step)


def _kept(paths: RunPaths, code: int | None) -> str:
    """What a run stopped by a write failure leaves to continue from, and how."""
    when = "once there is room" if code in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT) else "once that is fixed"
    try:
        t = load_checkpoint(paths.checkpoint)[1]["state"]["t"]
    except (OSError, ValueError, KeyError):
        return f"no checkpoint to continue from (start the run again with --overwrite {when})"
    return f"the checkpoint {paths.checkpoint} at t = {t:.3f} s (continue with --resume {when})"


def run(req: RunRequest) -> int:
    """Validate everything, lock the run file, then run the protocol into it; the exit code
    (0 done, 128 + signal when stopped by SIGINT/SIGTERM after a checkpoint)."""
    config, paths = _setup(req)
    try:
        with ExitStack() as stack:
            lock = RunLock(paths.run)
            with writing(lock.path):
                paths.run.parent.mkdir(parents=True, exist_ok=True)
                stack.enter_context(lock)
            resume = _resume_point(paths, config) if req.resume else None
            if not req.resume:
                _check_fresh(paths, req.overwrite)
            for tmp in temporaries(paths.checkpoint) + temporaries(paths.run):
                tmp.unlink(missing_ok=True)
            return _execute(req, config, paths, resume)
    except WriteError as exc:
        exc.args = (f"{exc}; kept: {_kept(paths, exc.errno)}",)
        raise


def _execute(req: RunRequest, config: Config, paths: RunPaths, resume: tuple[dict, dict] | None) -> int:
    """Run the protocol (from the checkpoint resume, if given) into the run file; the exit code."""
    protocol = Protocol(config, Simulator(config))
    sim = protocol.sim
    bed_cache = req.bed_cache
    wall = time.perf_counter()
    if resume is not None:
        arrays, meta = resume
        sim.load_state(arrays, meta["state"])
        writer = _reopen_writer(paths, meta)
    else:
        bed = bedcache.load_bed(bed_cache, config) if bed_cache and protocol.schedule.settle_end > 0 else None
        writer = _create_writer(req, protocol, paths, bed)
    run = _Run(protocol, paths, writer, req.quiet)
    start_step = sim.steps
    try:
        with _StopRequest() as stop:
            if resume is None:
                run.start(bed)
            code = run.go(stop, bed_cache)
    except SimulationError as exc:
        run.close()
        with writing(paths.run):
            mark_stopped(paths.run, sim.t, sim.steps, str(exc))  # `mixerlab status` and `analyze` say why
        kept = f"{paths.run} keeps {writer.n_frames} good frames"
        if paths.checkpoint.exists():
            kept += f" and {paths.checkpoint} the last checkpoint (continue with --resume, e.g. with a wider guard)"
        raise SimulationError(f"{exc}. {kept}") from None
    finally:
        run.close()
    with writing(paths.xdmf):
        write_xdmf(paths.run, paths.xdmf)
    if code == 0:
        run.log(f"wrote {paths.run}: {writer.n_frames} frames to t = {sim.t:.4f} s, "
                f"{sim.steps - start_step} steps in {time.perf_counter() - wall:.1f} s")
    return code
