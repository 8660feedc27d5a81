"""Run files (H5MD + SWMR), their XDMF sidecars, atomic checkpoints, and the lock of a run file."""
from mixerlab.io.atomic import temporaries
from mixerlab.io.checkpoint import load_checkpoint, save_checkpoint
from mixerlab.io.lock import RunFileLocked, RunLock
from mixerlab.io.repair import rebuild_run
from mixerlab.io.runfile import Run, read_run, run_parameters, run_provenance
from mixerlab.io.writer import RunWriter, clear_writer_flags, mark_stopped
from mixerlab.io.xdmf import write_xdmf

__all__ = ["Run", "RunFileLocked", "RunLock", "RunWriter", "clear_writer_flags", "load_checkpoint", "mark_stopped",
           "read_run", "rebuild_run", "run_parameters", "run_provenance", "save_checkpoint", "temporaries", "write_xdmf"]
