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
  / (root attributes)           the provenance keys, provenance_json, mixerlab_format(_version), and
                                stop_json while the run stands stopped by a guard: {"t", "step",
                                "diagnosis"} (set after the writer closed, removed when it is resumed)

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
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import h5py
import numpy as np

from mixerlab.model.frame import Frame

FORMAT = "mixerlab-run"
FORMAT_VERSION = 1
_PARTICLES = "particles/all"
_STEP = f"{_PARTICLES}/position/step"
_TIME = f"{_PARTICLES}/position/time"
_VECTORS = {"position": "m", "velocity": "m s-1", "angular_velocity": "rad s-1"}
_BUILTIN_OBSERVABLES = {"impeller_angle": "rad", "rpm": "rev min-1"}
_SCALAR_CHUNK = 1024
_SIGNATURE = b"\x89HDF\r\n\x1a\n"
STOP_ATTR = "stop_json"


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
    stop: dict | None = None  # {"t" [s], "step", "diagnosis"} of a run a stability guard stopped, else None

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
                   provenance=json.loads(f.attrs["provenance_json"]),
                   stop=json.loads(f.attrs[STOP_ATTR]) if STOP_ATTR in f.attrs else None)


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


def run_parameters(path: str | os.PathLike) -> dict:
    """The resolved config a run file was started with (as run_provenance, of a file no process writes)."""
    with _open_stopped(Path(path)) as (f, _):
        return json.loads(f["parameters"].attrs["config_json"])


def count_frames(f: h5py.File) -> int:
    """Number of complete frames: the shortest per-frame dataset."""
    return min(ds.shape[0] for ds in _series(f))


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
