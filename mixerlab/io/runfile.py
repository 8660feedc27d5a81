"""Run files: an H5MD 1.1 layout, written frame by frame with h5py in SWMR mode.

Layout (N particles, F frames; units in each value dataset's ``unit`` attribute):

  /h5md                         version=[1, 1]; author/name, creator/{name, version}
  /particles/all/box            dimension=3, boundary=["none", "none", "none"]
  /particles/all/radius         (N,) float32 [m], static
  /particles/all/id             (N,) int32 = 0..N-1, static (H5MD ids; XDMF Polyvertex connectivity)
  /particles/all/{position, velocity, angular_velocity}/value
                                (F, N, 3) float32 [m, m/s, rad/s], chunks (1, N, 3), uncompressed
  /particles/all/label/value    (F, N) int32, chunks (1, N); written at every frame (recolouring
                                changes it, and N int32 is cheap next to the vectors)
  /observables/{impeller_angle, rpm, <name>...}/value
                                (F,) float64 [rad, rev/min, as given]
  every time-dependent group also has step (F,) int64 and time (F,) float64 [s]: hard links to one
  shared pair, since every element is written at every frame.
  /parameters                   attribute config_json, and the same config as nested groups/attributes
  / (root attributes)           the provenance keys, provenance_json, mixerlab_format(_version)

All datasets exist before SWMR starts. A frame counts once every per-frame dataset holds it: readers
take the minimum length, so a writer killed between two resizes still leaves a readable file.

Write failures (disk full, file-size limit) raise OSError or RuntimeError and leave the file readable
up to the last complete frame. The layout is built in memory and written as one plain file, and
frames are written without a chunk cache, so HDF5 never holds data it cannot write (that crashes it
when it closes the file, at exit at the latest). A file no process writes any more, but which HDF5
will not reopen for writing (e.g. "truncated file" after a full disk), is read through
_StoppedFile, without SWMR: run_provenance() and rebuild_run().
"""
from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import h5py
import numpy as np

from mixerlab.frame import Frame

FORMAT = "mixerlab-run"
FORMAT_VERSION = 1
_PARTICLES = "particles/all"
_STEP = f"{_PARTICLES}/position/step"
_TIME = f"{_PARTICLES}/position/time"
_VECTORS = {"position": "m", "velocity": "m s-1", "angular_velocity": "rad s-1"}
_BUILTIN_OBSERVABLES = {"impeller_angle": "rad", "rpm": "rev min-1"}
_SCALAR_CHUNK = 1024
_SIGNATURE = b"\x89HDF\r\n\x1a\n"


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
        bad = [n for n in names if not n or "/" in n or n in _BUILTIN_OBSERVABLES]
        if bad or len(set(names)) != len(names):
            raise ValueError(f"observable names must be unique, non-empty, without '/' and not "
                             f"{sorted(_BUILTIN_OBSERVABLES)}: {names}")
        reserved = {"provenance_json", "mixerlab_format", "mixerlab_format_version"} & provenance.keys()
        if reserved:
            raise ValueError(f"provenance keys {sorted(reserved)} are reserved")
        image = io.BytesIO()
        with h5py.File(image, "w", libver="latest") as f:
            _create_layout(f, radius, parameters, provenance, names)
        with open(path, "wb") as fh:
            try:
                fh.write(image.getbuffer())
                fh.flush()
            except BaseException:
                path.unlink()  # no half-written run file
                raise
        self._attach(*_open_for_writing(path))

    @classmethod
    def append_to(cls, path: str | os.PathLike, *, after_step: int | None = None) -> RunWriter:
        """Reopen an existing run file to append frames (resume).

        Incomplete frames left by a killed writer are dropped, and with ``after_step`` so are the
        frames with step > after_step (those recorded after the checkpoint being resumed).
        No other process may be writing the file.
        """
        path = Path(path)
        clear_writer_flags(path)
        writer = cls.__new__(cls)
        writer._attach(*_open_for_writing(path, after_step))
        return writer

    def _attach(self, f: h5py.File, n_frames: int) -> None:
        self._f = f
        self._failed = False
        self.path = Path(f.filename)
        self.n_frames = n_frames
        self.n_particles = int(f[f"{_PARTICLES}/radius"].shape[0])
        self._particles = {name: f[f"{_PARTICLES}/{name}/value"] for name in (*_VECTORS, "label")}
        self._observables = {name: g["value"] for name, g in f["observables"].items()}

    @property
    def observables(self) -> list[str]:
        """Names of the extra observables accepted by write_frame."""
        return [n for n in self._observables if n not in _BUILTIN_OBSERVABLES]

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
        rows += [(self._f[_STEP], frame.step), (self._f[_TIME], frame.t)]  # step/time last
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


@dataclass(frozen=True, eq=False)
class Run:
    """A run file read back: per-frame scalars in memory, particle arrays read from disk on access.

    times [s], steps, impeller_angle [rad], rpm [rev/min], observables: (F,) arrays;
    radius: (N,) [m]; parameters: the resolved config; provenance: as given to the writer.
    """

    path: Path
    n_frames: int
    times: np.ndarray
    steps: np.ndarray
    radius: np.ndarray
    impeller_angle: np.ndarray
    rpm: np.ndarray
    observables: dict[str, np.ndarray]
    parameters: dict
    provenance: dict

    @property
    def n_particles(self) -> int:
        return int(self.radius.shape[0])

    @cached_property
    def positions(self) -> np.ndarray:
        """(F, N, 3) float32 [m], read on first access."""
        return self._read_all("position")

    @cached_property
    def velocities(self) -> np.ndarray:
        """(F, N, 3) float32 [m/s], read on first access."""
        return self._read_all("velocity")

    @cached_property
    def angular_velocities(self) -> np.ndarray:
        """(F, N, 3) float32 [rad/s], read on first access."""
        return self._read_all("angular_velocity")

    @cached_property
    def labels(self) -> np.ndarray:
        """(F, N) int32, read on first access; labels_at(i) reads one frame."""
        return self._read_all("label")

    def labels_at(self, i: int) -> np.ndarray:
        """(N,) int32 labels of frame i."""
        with open_run_h5(self.path) as f:
            return f[f"{_PARTICLES}/label/value"][self._index(i)]

    def frame(self, i: int) -> Frame:
        """Frame i (negative indices count from the end)."""
        with open_run_h5(self.path) as f:
            return self._frame(f, self._index(i))

    def iter_frames(self) -> Iterator[Frame]:
        """Yield the frames in order, reading one at a time."""
        with open_run_h5(self.path) as f:
            for i in range(self.n_frames):
                yield self._frame(f, i)

    def _index(self, i: int) -> int:
        if not -self.n_frames <= i < self.n_frames:
            raise IndexError(f"frame {i} out of range for {self.n_frames} frames")
        return i % self.n_frames

    def _read_all(self, element: str) -> np.ndarray:
        with open_run_h5(self.path) as f:
            return f[f"{_PARTICLES}/{element}/value"][: self.n_frames]

    def _frame(self, f: h5py.File, i: int) -> Frame:
        p = f[_PARTICLES]
        return Frame(t=float(self.times[i]), step=int(self.steps[i]), x=p["position/value"][i],
                     v=p["velocity/value"][i], omega=p["angular_velocity/value"][i],
                     radius=self.radius.copy(), labels=p["label/value"][i],
                     impeller_angle=float(self.impeller_angle[i]), rpm=float(self.rpm[i]))


def read_run(path: str | os.PathLike) -> Run:
    """Open a run file, also one still being written or whose writer was killed (complete frames only)."""
    path = Path(path)
    with open_run_h5(path) as f:
        n = count_frames(f)
        obs = {name: g["value"][:n] for name, g in f["observables"].items()}
        return Run(path=path, n_frames=n, times=f[_TIME][:n], steps=f[_STEP][:n],
                   radius=f[f"{_PARTICLES}/radius"][:], impeller_angle=obs.pop("impeller_angle"),
                   rpm=obs.pop("rpm"), observables=obs,
                   parameters=json.loads(f["parameters"].attrs["config_json"]),
                   provenance=json.loads(f.attrs["provenance_json"]))


def open_run_h5(path: str | os.PathLike) -> h5py.File:
    """Open a MixerLab run file read-only as an SWMR reader; ValueError if it is not one."""
    f = h5py.File(path, "r", libver="latest", swmr=True)
    try:
        _check_format(f, path)
    except ValueError:
        f.close()
        raise
    return f


def run_provenance(path: str | os.PathLike) -> dict:
    """The provenance of a run file no process is writing, also of one truncated by a full disk;
    unlike read_run it fails at once on damaged metadata (an SWMR reader retries it for hours)."""
    with _open_stopped(Path(path)) as (f, _):
        return json.loads(f.attrs["provenance_json"])


def rebuild_run(path: str | os.PathLike, *, after_step: int) -> int:
    """Rewrite a run file no process is writing from what can still be read of it (e.g. one truncated
    by a full disk, which HDF5 will not reopen for writing): its frames with step <= after_step, up to
    the first one that is not wholly inside the file or cannot be read. Returns how many were kept.

    The copy is written beside it as a hidden `.NAME.XXXXXXXX.tmp`, then replaces it. ValueError,
    with nothing written, if not even the first frame can be read; OSError if the copy cannot be written.
    """
    path = Path(path)
    with _open_stopped(path) as (f, size):
        try:
            n, radius = count_frames(f), f[f"{_PARTICLES}/radius"][:]
            header = {"parameters": json.loads(f["parameters"].attrs["config_json"]),
                      "provenance": json.loads(f.attrs["provenance_json"]),
                      "observables": [name for name in f["observables"] if name not in _BUILTIN_OBSERVABLES]}
        except (OSError, RuntimeError, KeyError) as exc:
            raise ValueError(str(exc)) from None
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        try:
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
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return writer.n_frames


def _stored_frame(f: h5py.File, i: int, radius: np.ndarray, size: int) -> tuple[Frame, dict[str, float]]:
    """(frame i, its extra observables); ValueError if its data is not wholly in the file's first size
    bytes (a truncated file reads as zeros past its end, without an error)."""
    series = _series(f)
    for ds in series:
        info = ds.id.get_chunk_info_by_coord((i, *[0] * (ds.ndim - 1)))
        if info.byte_offset is None or info.byte_offset + info.size > size:
            raise ValueError(f"frame {i} of {ds.name} is not in the file")
    p = f[_PARTICLES]
    obs = {name: float(g["value"][i]) for name, g in f["observables"].items()}
    frame = Frame(t=float(f[_TIME][i]), step=int(f[_STEP][i]), x=p["position/value"][i], v=p["velocity/value"][i],
                  omega=p["angular_velocity/value"][i], radius=radius, labels=p["label/value"][i],
                  impeller_angle=obs.pop("impeller_angle"), rpm=obs.pop("rpm"))
    return frame, obs


@contextmanager
def _open_stopped(path: Path) -> Iterator[tuple[h5py.File, int]]:
    """(file, bytes really in it): a run file opened read-only through a _StoppedFile."""
    with _StoppedFile(path) as view, h5py.File(view, "r") as f:
        _check_format(f, path)
        yield f, view.size


class _StoppedFile(io.RawIOBase):
    """A read-only view of a file no process writes, as HDF5 expects a closed one: the writer flags
    cleared, and the bytes a truncation cut off read as zeros up to the end the superblock records.
    HDF5 opens it without SWMR, so damaged metadata fails at once (an SWMR reader retries for hours)."""

    def __init__(self, path: Path):
        self._fh = open(path, "rb")
        try:
            self.size = os.fstat(self._fh.fileno()).st_size
            self._head, eof = _closed_superblock(self._fh, path)
        except BaseException:
            self._fh.close()
            raise
        self._end, self._pos = max(self.size, eof), 0

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._pos

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        self._pos = offset + (0, self._pos, self._end)[whence]
        return self._pos

    def readinto(self, buffer) -> int:
        view = memoryview(buffer).cast("B")[: max(0, self._end - self._pos)]
        self._fh.seek(self._pos)
        got = self._fh.readinto(view)
        view[got:] = bytes(len(view) - got)  # past the real end of the file
        head = self._head[self._pos:self._pos + len(view)]
        view[:len(head)] = head
        self._pos += len(view)
        return len(view)

    def close(self) -> None:
        self._fh.close()
        super().close()


def _open_for_writing(path: Path, after_step: int | None = None) -> tuple[h5py.File, int]:
    """(file, frames): a run file opened for SWMR appends without a chunk cache (see the module
    docstring), cut to its complete frames with step <= after_step."""
    f = h5py.File(path, "r+", libver="latest", rdcc_nbytes=0)
    try:
        _check_format(f, path)
        n = count_frames(f)
        if after_step is not None:
            n = int(np.searchsorted(f[_STEP][:n], after_step, side="right"))
        for ds in _series(f):
            ds.resize(n, axis=0)
        f.swmr_mode = True
    except BaseException:
        f.close()
        raise
    return f, n


def count_frames(f: h5py.File) -> int:
    """Number of complete frames: the shortest per-frame dataset."""
    return min(ds.shape[0] for ds in _series(f))


def clear_writer_flags(path: str | os.PathLike) -> bool:
    """Clear the 'open for (SWMR) write' superblock flags a killed writer leaves (like ``h5clear -s``).

    Until then plain HDF5 opens (h5py.File(path), HDFView) refuse the file; SWMR readers such as
    read_run do not need this. Only call it when no writer is alive. Returns True if flags were set.
    """
    with open(path, "r+b") as fh:
        block, _ = _closed_superblock(fh, path)
        fh.seek(0)
        if fh.read(len(block)) == block:
            return False
        fh.seek(0)
        fh.write(block)
        fh.flush()
        os.fsync(fh.fileno())
    return True


def _closed_superblock(fh, path) -> tuple[bytes, int]:
    """(the superblock through its checksum with the writer flags cleared, the end-of-file address it
    records); (b"", 0) for versions 0 and 1, which have neither. ValueError if it is not HDF5's."""
    fh.seek(0)
    head = fh.read(12)
    if head[:8] != _SIGNATURE:
        raise ValueError(f"{path} is not an HDF5 file (no superblock at offset 0)")
    if head[8] not in (2, 3):
        return b"", 0
    size = head[9]  # of an address; base, extension, EOF and root addresses follow, then the checksum
    block = bytearray(head + fh.read(4 * size))
    if len(block) < 12 + 4 * size or _lookup3(bytes(block)) != int.from_bytes(fh.read(4), "little"):
        raise ValueError(f"{path}: superblock checksum mismatch")
    block[11] = 0
    base, eof = (int.from_bytes(block[12 + k * size:12 + (k + 1) * size], "little") for k in (0, 2))
    return bytes(block) + _lookup3(bytes(block)).to_bytes(4, "little"), base + eof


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

    particles = f.create_group(_PARTICLES)
    box = particles.create_group("box")
    box.attrs["dimension"] = 3
    box.attrs["boundary"] = ["none"] * 3
    particles.create_dataset("radius", data=radius).attrs["unit"] = "m"
    particles.create_dataset("id", data=np.arange(n, dtype=np.int32))
    step = f.create_dataset(_STEP, (0,), maxshape=(None,), chunks=(_SCALAR_CHUNK,), dtype=np.int64)
    time = f.create_dataset(_TIME, (0,), maxshape=(None,), chunks=(_SCALAR_CHUNK,), dtype=np.float64)
    time.attrs["unit"] = "s"

    def series(group: str, tail: tuple, dtype, chunks: tuple, unit: str | None) -> None:
        g = f.require_group(group)
        value = g.create_dataset("value", (0, *tail), maxshape=(None, *tail), chunks=chunks, dtype=dtype)
        if unit:
            value.attrs["unit"] = unit
        if "step" not in g:
            g["step"], g["time"] = step, time  # hard links

    for name, unit in _VECTORS.items():
        series(f"{_PARTICLES}/{name}", (n, 3), np.float32, (1, n, 3), unit)
    series(f"{_PARTICLES}/label", (n,), np.int32, (1, n), None)
    for name in (*_BUILTIN_OBSERVABLES, *observables):
        series(f"observables/{name}", (), np.float64, (_SCALAR_CHUNK,), _BUILTIN_OBSERVABLES.get(name))


def _series(f: h5py.File) -> list[h5py.Dataset]:
    """Every per-frame dataset (first axis unlimited), each once."""
    found = []
    f.visititems(lambda _, obj: found.append(obj)
                 if isinstance(obj, h5py.Dataset) and obj.maxshape[:1] == (None,) else None)
    return found


def _check_format(f: h5py.File, path) -> None:
    if f.attrs.get("mixerlab_format") != FORMAT:
        raise ValueError(f"{path} is not a MixerLab run file")
    if f.attrs["mixerlab_format_version"] > FORMAT_VERSION:
        raise ValueError(f"{path} has run file format version {f.attrs['mixerlab_format_version']}, "
                         f"newer than this MixerLab's {FORMAT_VERSION}")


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


def _lookup3(data: bytes, initval: int = 0) -> int:
    """Bob Jenkins' lookup3 hashlittle, the checksum HDF5 uses for superblock v2/3."""
    mask = 0xFFFFFFFF

    def rot(x: int, k: int) -> int:
        return ((x << k) | (x >> (32 - k))) & mask

    length = len(data)
    a = b = c = (0xDEADBEEF + length + initval) & mask
    i = 0
    while length - i > 12:
        a = (a + int.from_bytes(data[i:i + 4], "little")) & mask
        b = (b + int.from_bytes(data[i + 4:i + 8], "little")) & mask
        c = (c + int.from_bytes(data[i + 8:i + 12], "little")) & mask
        for r1, r2, r3 in ((4, 6, 8), (16, 19, 4)):  # mix()
            a = ((a - c) & mask) ^ rot(c, r1)
            c = (c + b) & mask
            b = ((b - a) & mask) ^ rot(a, r2)
            a = (a + c) & mask
            c = ((c - b) & mask) ^ rot(b, r3)
            b = (b + a) & mask
        i += 12
    if length == i:
        return c
    tail = data[i:] + bytes(12 - (length - i))
    a = (a + int.from_bytes(tail[0:4], "little")) & mask
    b = (b + int.from_bytes(tail[4:8], "little")) & mask
    c = (c + int.from_bytes(tail[8:12], "little")) & mask
    c = ((c ^ b) - rot(b, 14)) & mask  # final()
    a = ((a ^ c) - rot(c, 11)) & mask
    b = ((b ^ a) - rot(a, 25)) & mask
    c = ((c ^ b) - rot(b, 16)) & mask
    a = ((a ^ c) - rot(c, 4)) & mask
    b = ((b ^ a) - rot(a, 14)) & mask
    c = ((c ^ b) - rot(b, 24)) & mask
    return c
