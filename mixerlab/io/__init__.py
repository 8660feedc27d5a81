"""Run files (H5MD + SWMR), their XDMF sidecars, and atomic checkpoints."""
from mixerlab.io.checkpoint import load_checkpoint, save_checkpoint
from mixerlab.io.runfile import Run, RunWriter, clear_writer_flags, read_run
from mixerlab.io.xdmf import write_xdmf

__all__ = ["Run", "RunWriter", "clear_writer_flags", "load_checkpoint", "read_run", "save_checkpoint",
           "write_xdmf"]
