"""Run files no process writes any more, which HDF5 will not reopen for writing: rebuilt from their
readable frames (rebuild_run), read as h5clear opens a file (runfile.stopped_fapl), without SWMR."""
from __future__ import annotations

import json
import os
import shutil
from contextlib import ExitStack
from pathlib import Path

import h5py
import numpy as np

from mixerlab.model.frame import Frame

from mixerlab.io.atomic import atomic_path
from mixerlab.io.runfile import (BUILTIN_OBSERVABLES, PARTICLES, STEP, TIME, count_frames, open_stopped,
                                 per_frame_datasets)
from mixerlab.io.writer import RunWriter


def rebuild_run(path: str | os.PathLike, *, after_step: int) -> int:
    """Rewrite a run file no process is writing from what can still be read of it (e.g. one truncated
    by a full disk, which HDF5 will not reopen for writing): its frames with step <= after_step, up to
    the first one that is not wholly inside the file or cannot be read. Returns how many were kept.

    The copy is written beside it as a hidden `.NAME.XXXXXXXX.tmp` (io.atomic.atomic_path), then
    replaces it. ValueError, with nothing written, if not even the first frame can be read; OSError if
    the copy cannot be written.
    """
    path = Path(path)
    with ExitStack() as stack:
        try:
            f, size = stack.enter_context(open_stopped(path))
            n, radius = count_frames(f), f[f"{PARTICLES}/radius"][:]
            header = {"parameters": json.loads(f["parameters"].attrs["config_json"]),
                      "provenance": json.loads(f.attrs["provenance_json"]),
                      "observables": [name for name in f["observables"] if name not in BUILTIN_OBSERVABLES]}
        except (OSError, RuntimeError, KeyError) as exc:
            raise ValueError(str(exc)) from None
        with atomic_path(path) as tmp:
            with RunWriter(tmp, radius=radius, overwrite=True, **header) as writer:
                for i in range(n):
                    try:
                        frame, observables = _stored_frame(f, i, radius, size)
                    except (OSError, RuntimeError, ValueError):
                        break
                    if frame.step > after_step:
                        break
                    writer.write_frame(frame, observables)
            if writer.n_frames == 0:
                raise ValueError("not even its first frame can be read")
            shutil.copymode(path, tmp)
    return writer.n_frames


def _stored_frame(f: h5py.File, i: int, radius: np.ndarray, size: int) -> tuple[Frame, dict[str, float]]:
    """(frame i, its extra observables); ValueError if its data is not wholly in the file's first size
    bytes (a truncated file reads as zeros past its end, without an error)."""
    for ds in per_frame_datasets(f):
        info = ds.id.get_chunk_info_by_coord((i, *[0] * (ds.ndim - 1)))
        if info.byte_offset is None or info.byte_offset + info.size > size:
            raise ValueError(f"frame {i} of {ds.name} is not in the file")
    p = f[PARTICLES]
    obs = {name: float(g["value"][i]) for name, g in f["observables"].items()}
    frame = Frame(t=float(f[TIME][i]), step=int(f[STEP][i]), x=p["position/value"][i], v=p["velocity/value"][i],
                  omega=p["angular_velocity/value"][i], radius=radius, labels=p["label/value"][i],
                  impeller_angle=obs.pop("impeller_angle"), rpm=obs.pop("rpm"))
    return frame, obs
