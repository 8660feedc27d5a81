"""RunWriter: a run file written frame by frame in SWMR mode (the layout is in runfile.py)."""
from __future__ import annotations

import io
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np

from mixerlab.model.frame import Frame

from mixerlab.io.atomic import atomic_path
from mixerlab.io.lock import RunFileLocked
from mixerlab.io.runfile import (BUILTIN_OBSERVABLES, FORMAT, FORMAT_VERSION, PARTICLES, SCALAR_CHUNK, STEP, STOP_ATTR,
                                 TIME, VECTORS, check_format, count_frames, open_stopped_h5, per_frame_datasets,
                                 stopped_fapl)


class RunWriter:
    """Append Frames to an H5MD run file; use as a context manager.

    ``RunWriter(path, ...)`` creates a new file; ``RunWriter.append_to(path)`` reopens one to resume.
    ``observables`` names the extra scalar per-frame series (float64) given to ``write_frame``.
    """

    def __init__(self, path: str | os.PathLike, *, radius: np.ndarray, parameters: dict,
                 provenance: dict, observables: Sequence[str] = (), overwrite: bool = False):
        path = Path(path)
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} already exists; pass --overwrite to replace it or --resume to continue it")
        radius = np.asarray(radius, dtype=np.float32)
        if radius.ndim != 1 or radius.size == 0:
            raise ValueError(f"radius must be a non-empty (N,) array, got shape {radius.shape}")
        names = list(observables)
        bad = [n for n in names if not n or "/" in n or n in BUILTIN_OBSERVABLES]
        if bad or len(set(names)) != len(names):
            raise ValueError(f"observable names must be unique, non-empty, without '/' and not "
                             f"{sorted(BUILTIN_OBSERVABLES)}: {names}")
        reserved = {"provenance_json", "mixerlab_format", "mixerlab_format_version"} & provenance.keys()
        if reserved:
            raise ValueError(f"provenance keys {sorted(reserved)} are reserved")
        image = io.BytesIO()
        with h5py.File(image, "w", libver="latest") as f:
            _create_layout(f, radius, parameters, provenance, names)
        f = None
        try:  # readers see path only once it is whole and in SWMR mode (no file lock held)
            with atomic_path(path) as tmp:
                tmp.write_bytes(image.getbuffer())
                f, n_frames = _open_for_writing(tmp)
        except BaseException:
            if f is not None:
                f.close()
            raise
        self._attach(f, n_frames, path)

    @classmethod
    def append_to(cls, path: str | os.PathLike, *, after_step: int | None = None) -> RunWriter:
        """Reopen an existing run file to append frames (resume).

        Incomplete frames left by a killed writer are dropped, and with ``after_step`` so are the
        frames with step > after_step (those recorded after the checkpoint being resumed).
        No other process may be writing the file.
        """
        path = Path(path)
        writer = cls.__new__(cls)
        writer._attach(*_open_for_writing(path, after_step, stopped=True), path)
        return writer

    def _attach(self, f: h5py.File, n_frames: int, path: Path) -> None:
        self._f = f
        self._failed = False
        self.path = path
        self.n_frames = n_frames
        self.n_particles = int(f[f"{PARTICLES}/radius"].shape[0])
        self._particles = {name: f[f"{PARTICLES}/{name}/value"] for name in (*VECTORS, "label")}
        self._observables = {name: g["value"] for name, g in f["observables"].items()}

    @property
    def observables(self) -> list[str]:
        """Names of the extra observables accepted by write_frame."""
        return [n for n in self._observables if n not in BUILTIN_OBSERVABLES]

    def write_frame(self, frame: Frame, observables: dict[str, float] | None = None) -> None:
        """Append one frame, then flush. Observables not given are written as NaN."""
        obs = dict(observables or {})
        unknown = sorted(obs.keys() - set(self.observables))
        if unknown:
            raise ValueError(f"unknown observables {unknown}; the file was created with {self.observables}")
        n = self.n_particles
        for name, arr, shape in (("x", frame.x, (n, 3)), ("v", frame.v, (n, 3)),
                                 ("omega", frame.omega, (n, 3)), ("labels", frame.labels, (n,))):
            if np.shape(arr) != shape:
                raise ValueError(f"frame.{name} has shape {np.shape(arr)}, expected {shape}")
        obs |= {"impeller_angle": frame.impeller_angle, "rpm": frame.rpm}
        rows = [(self._particles["position"], frame.x), (self._particles["velocity"], frame.v),
                (self._particles["angular_velocity"], frame.omega), (self._particles["label"], frame.labels)]
        rows += [(ds, obs.get(name, np.nan)) for name, ds in self._observables.items()]
        rows += [(self._f[STEP], frame.step), (self._f[TIME], frame.t)]  # step/time last
        i = self.n_frames
        try:
            for ds, value in rows:
                ds.resize(i + 1, axis=0)
                ds[i] = value
            self._f.flush()
        except BaseException:
            self._failed = True
            raise
        self.n_frames = i + 1

    def last(self, name: str) -> float:
        """The last frame's value of observable name [its unit]; NaN without frames or without that series."""
        if self.n_frames == 0 or name not in self._observables:
            return float("nan")
        return float(self._observables[name][self.n_frames - 1])

    def close(self) -> None:
        """Close the file (idempotent). After a failed write it closes as far as HDF5 can, silently:
        the write raised the error already."""
        if not self._f.id.valid:
            return
        try:
            self._f.close()
        except (OSError, RuntimeError):
            if not self._failed:
                self._failed = True
                raise

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


READERS_WAIT_S = 30.0  # how long a writer waits for other processes' readers to close a run file [s]


def _open_read_write(path: Path, *, stopped: bool = False, rdcc_nbytes: int | None = None) -> h5py.File:
    """h5py.File(path, "r+"), with rdcc_nbytes of chunk cache if given, and if stopped with the writer
    flags a killed writer left cleared (stopped_fapl). A reader in another process holds HDF5's file
    lock while it has the file open (only a writer already in SWMR mode holds none), so this waits up
    to READERS_WAIT_S for readers to let go, then raises RunFileLocked."""
    deadline = time.monotonic() + READERS_WAIT_S
    while True:
        try:
            if stopped:
                return open_stopped_h5(path, h5py.h5f.ACC_RDWR, stopped_fapl(rdcc_nbytes=rdcc_nbytes))
            return h5py.File(path, "r+", libver="latest", rdcc_nbytes=rdcc_nbytes)
        except BlockingIOError:
            if time.monotonic() > deadline:
                raise RunFileLocked(f"'{path}' is held open by another process for over {READERS_WAIT_S:g} s "
                                    f"(a reader: mixerlab analyze, the lab or a notebook); close it, then run "
                                    f"again") from None
            time.sleep(0.05)


def _open_for_writing(path: Path, after_step: int | None = None, stopped: bool = False) -> tuple[h5py.File, int]:
    """(file, frames): a run file opened for SWMR appends without a chunk cache (see the module
    docstring), cut to its complete frames with step <= after_step; stopped: as _open_read_write."""
    f = _open_read_write(path, stopped=stopped, rdcc_nbytes=0)
    try:
        check_format(f, path)
        if STOP_ATTR in f.attrs:
            del f.attrs[STOP_ATTR]  # resumed: no longer stopped
        n = count_frames(f)
        if after_step is not None:
            n = int(np.searchsorted(f[STEP][:n], after_step, side="right"))
        for ds in per_frame_datasets(f):
            ds.resize(n, axis=0)
        f.swmr_mode = True
    except BaseException:
        f.close()
        raise
    return f, n


def mark_stopped(path: str | os.PathLike, t: float, step: int, diagnosis: str) -> None:
    """Record in a closed run file that a stability guard stopped it at time t [s], step, and why
    (Run.stop); resuming it removes the record."""
    with _open_read_write(Path(path)) as f:
        f.attrs[STOP_ATTR] = json.dumps({"t": float(t), "step": int(step), "diagnosis": diagnosis})


def _create_layout(f: h5py.File, radius: np.ndarray, parameters: dict, provenance: dict,
                   observables: list[str]) -> None:
    n = radius.shape[0]
    f.attrs["mixerlab_format"] = FORMAT
    f.attrs["mixerlab_format_version"] = FORMAT_VERSION
    f.attrs["provenance_json"] = json.dumps(provenance, default=_json_default)
    for key, value in provenance.items():
        f.attrs[key] = _attr_value(value)
    h5md = f.create_group("h5md")
    h5md.attrs["version"] = np.array([1, 1], dtype=np.int32)
    h5md.create_group("author").attrs["name"] = "mixerlab"
    creator = h5md.create_group("creator")
    creator.attrs["name"] = "mixerlab"
    creator.attrs["version"] = str(provenance.get("version", "unknown"))

    params = f.create_group("parameters")
    params.attrs["config_json"] = json.dumps(parameters, default=_json_default)
    _write_nested(params, parameters)

    particles = f.create_group(PARTICLES)
    box = particles.create_group("box")
    box.attrs["dimension"] = 3
    box.attrs["boundary"] = ["none"] * 3
    particles.create_dataset("radius", data=radius).attrs["unit"] = "m"
    particles.create_dataset("id", data=np.arange(n, dtype=np.int32))
    step = f.create_dataset(STEP, (0,), maxshape=(None,), chunks=(SCALAR_CHUNK,), dtype=np.int64)
    time = f.create_dataset(TIME, (0,), maxshape=(None,), chunks=(SCALAR_CHUNK,), dtype=np.float64)
    time.attrs["unit"] = "s"

    def series(group: str, tail: tuple, dtype, chunks: tuple, unit: str | None) -> None:
        g = f.require_group(group)
        value = g.create_dataset("value", (0, *tail), maxshape=(None, *tail), chunks=chunks, dtype=dtype)
        if unit:
            value.attrs["unit"] = unit
        if "step" not in g:
            g["step"], g["time"] = step, time  # hard links

    for name, unit in VECTORS.items():
        series(f"{PARTICLES}/{name}", (n, 3), np.float32, (1, n, 3), unit)
    series(f"{PARTICLES}/label", (n,), np.int32, (1, n), None)
    for name in (*BUILTIN_OBSERVABLES, *observables):
        series(f"observables/{name}", (), np.float64, (SCALAR_CHUNK,), BUILTIN_OBSERVABLES.get(name))


def _write_nested(group: h5py.Group, config: dict) -> None:
    """Mirror a nested dict as subgroups (dicts) and attributes (everything else), for HDFView."""
    for key, value in config.items():
        if isinstance(value, dict):
            _write_nested(group.create_group(str(key)), value)
        else:
            group.attrs[str(key)] = _attr_value(value)


def _attr_value(value):
    """An HDF5-storable form: scalars and strings as is, flat numeric/str lists as arrays, else JSON."""
    if isinstance(value, (bool, float, str, np.generic)) or (isinstance(value, int) and -2**63 <= value < 2**63):
        return value
    if isinstance(value, (list, tuple)) and value:
        if all(isinstance(v, str) for v in value):
            return list(value)
        if all(isinstance(v, (bool, int, float)) for v in value):
            arr = np.asarray(value)
            if arr.dtype.kind in "biuf":
                return arr
    return json.dumps(value, default=_json_default)


def _json_default(obj):
    if isinstance(obj, (np.generic, np.ndarray)):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def clear_writer_flags(path: str | os.PathLike) -> None:
    """Clear the 'open for (SWMR) write' superblock flags a killed writer leaves, as ``h5clear -s`` does
    (stopped_fapl); RunWriter.append_to does it itself.

    Until then plain HDF5 opens (h5py.File(path), HDFView) refuse the file; SWMR readers such as
    read_run do not need this. Only call it when no writer is alive.
    """
    _open_read_write(Path(path), stopped=True).close()
