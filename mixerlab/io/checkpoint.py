"""Atomic checkpoints: named numpy arrays plus JSON metadata in one HDF5 file."""
from __future__ import annotations

import io
import json
import os
from pathlib import Path

import h5py
import numpy as np

from mixerlab.io.atomic import atomic_path

FORMAT = "mixerlab-checkpoint"
FORMAT_VERSION = 1


def save_checkpoint(path: str | os.PathLike, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Write arrays and meta to path atomically.

    The HDF5 file is built in memory, written to a hidden temporary `.NAME.XXXXXXXX.tmp` in the same
    directory, fsynced, then os.replace()d onto path (io.atomic.atomic_path), so a crash leaves either
    the previous checkpoint or the new one, never a torn file, and a failed write (disk full, file-size
    limit) is a plain OSError that leaves HDF5 unharmed. meta must be JSON-serialisable (step, time [s], impeller angle
    [rad], rng state, fingerprint ...).
    """
    path = Path(path)
    meta_json = json.dumps(meta)
    bad = [name for name in arrays if not name or "/" in name]
    if bad:
        raise ValueError(f"array names must be non-empty and without '/': {bad}")
    image = io.BytesIO()
    with h5py.File(image, "w") as f:
        f.attrs["mixerlab_format"] = FORMAT
        f.attrs["mixerlab_format_version"] = FORMAT_VERSION
        f.attrs["meta_json"] = meta_json
        group = f.create_group("arrays")
        for name, array in arrays.items():
            group.create_dataset(name, data=np.asarray(array))
    with atomic_path(path) as tmp:
        tmp.write_bytes(image.getbuffer())


def load_checkpoint(path: str | os.PathLike, arrays: bool = True) -> tuple[dict[str, np.ndarray], dict]:
    """Read (arrays, meta) written by save_checkpoint ({} for arrays when arrays is False: only the
    meta is read); ValueError if path is not a MixerLab checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    if not h5py.is_hdf5(path):
        raise ValueError(f"{path} is not a MixerLab checkpoint (not an HDF5 file)")
    with h5py.File(path, "r") as f:
        if f.attrs.get("mixerlab_format") != FORMAT:
            raise ValueError(f"{path} is not a MixerLab checkpoint (no '{FORMAT}' marker)")
        if f.attrs["mixerlab_format_version"] > FORMAT_VERSION:
            raise ValueError(f"{path} has checkpoint format version {f.attrs['mixerlab_format_version']}, "
                             f"newer than this MixerLab's {FORMAT_VERSION}")
        data = {name: ds[...] for name, ds in f["arrays"].items()} if arrays else {}
        return data, json.loads(f.attrs["meta_json"])
