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
will not reopen for writing (e.g. "truncated file" after a full disk), is read as h5clear opens one
(stopped_fapl), without SWMR: run_provenance() and rebuild_run().
"""
from __future__ import annotations

import ctypes
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import h5py
import numpy as np
from h5py._objects import phil  # h5py's lock around every HDF5 call

from mixerlab.model.frame import Frame

FORMAT = "mixerlab-run"
FORMAT_VERSION = 1
# the layout above, shared with writer.py and repair.py: paths, the vectors' and built-in observables' units
# (H5MD unit strings), and the chunk length [frames] of a scalar series
PARTICLES = "particles/all"
STEP = f"{PARTICLES}/position/step"
TIME = f"{PARTICLES}/position/time"
VECTORS = {"position": "m", "velocity": "m s-1", "angular_velocity": "rad s-1"}
BUILTIN_OBSERVABLES = {"impeller_angle": "rad", "rpm": "rev min-1"}
SCALAR_CHUNK = 1024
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
            return f[f"{PARTICLES}/label/value"][self._index(i)]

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
            return f[f"{PARTICLES}/{element}/value"][: self.n_frames]

    def _frame(self, f: h5py.File, i: int) -> Frame:
        p = f[PARTICLES]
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
        return Run(path=path, n_frames=n, times=f[TIME][:n], steps=f[STEP][:n],
                   radius=f[f"{PARTICLES}/radius"][:], impeller_angle=obs.pop("impeller_angle"),
                   rpm=obs.pop("rpm"), observables=obs,
                   parameters=json.loads(f["parameters"].attrs["config_json"]),
                   provenance=json.loads(f.attrs["provenance_json"]),
                   stop=json.loads(f.attrs[STOP_ATTR]) if STOP_ATTR in f.attrs else None)


def open_run_h5(path: str | os.PathLike) -> h5py.File:
    """Open a MixerLab run file read-only as an SWMR reader; ValueError if it is not one."""
    f = h5py.File(path, "r", libver="latest", swmr=True)
    try:
        check_format(f, path)
    except ValueError:
        f.close()
        raise
    return f


def run_provenance(path: str | os.PathLike) -> dict:
    """The provenance of a run file no process is writing, also of one truncated by a full disk;
    unlike read_run it fails at once on damaged metadata (an SWMR reader retries it for hours)."""
    with open_stopped(Path(path)) as (f, _):
        return json.loads(f.attrs["provenance_json"])


def run_parameters(path: str | os.PathLike) -> dict:
    """The resolved config a run file was started with (as run_provenance, of a file no process writes)."""
    with open_stopped(Path(path)) as (f, _):
        return json.loads(f["parameters"].attrs["config_json"])


def count_frames(f: h5py.File) -> int:
    """Number of complete frames: the shortest per-frame dataset."""
    return min(ds.shape[0] for ds in per_frame_datasets(f))


def per_frame_datasets(f: h5py.File) -> list[h5py.Dataset]:
    """Every per-frame dataset (first axis unlimited), each once."""
    found = []
    f.visititems(lambda _, obj: found.append(obj)
                 if isinstance(obj, h5py.Dataset) and obj.maxshape[:1] == (None,) else None)
    return found


def check_format(f: h5py.File, path) -> None:
    """ValueError unless f is a MixerLab run file of a format version this MixerLab reads."""
    if f.attrs.get("mixerlab_format") != FORMAT:
        raise ValueError(f"{path} is not a MixerLab run file")
    if f.attrs["mixerlab_format_version"] > FORMAT_VERSION:
        raise ValueError(f"{path} has run file format version {f.attrs['mixerlab_format_version']}, "
                         f"newer than this MixerLab's {FORMAT_VERSION}")


@contextmanager
def open_stopped(path: Path) -> Iterator[tuple[h5py.File, int]]:
    """(file, bytes really in it): a run file no process writes, opened read-only as h5clear opens one
    (stopped_fapl: its writer flags and a truncation ignored), without SWMR."""
    size = path.stat().st_size
    with open_stopped_h5(path, h5py.h5f.ACC_RDONLY, stopped_fapl(skip_eof_check=True)) as f:
        check_format(f, path)
        yield f, size


def open_stopped_h5(path: Path, flags: int, fapl: h5py.h5p.PropFAID) -> h5py.File:
    """h5py.File of h5py.h5f.open(path, flags, fapl); ValueError if path is a file but not an HDF5 one."""
    try:
        return h5py.File(h5py.h5f.open(os.fsencode(path), flags, fapl=fapl))
    except OSError:
        if path.is_file() and not h5py.is_hdf5(path):
            raise ValueError(f"{path} is not an HDF5 file") from None
        raise


_H5Pset = ctypes.CDLL(h5py.h5p.__file__).H5Pset  # resolved in h5py.h5p's own libhdf5
_H5Pset.argtypes, _H5Pset.restype = [ctypes.c_int64, ctypes.c_char_p, ctypes.c_void_p], ctypes.c_int


def stopped_fapl(*, skip_eof_check: bool = False, rdcc_nbytes: int | None = None) -> h5py.h5p.PropFAID:
    """A file access property list (HDF5's latest format; rdcc_nbytes of chunk cache if given) that opens
    a file as HDF5's own h5clear tool does. Its "open for (SWMR) write" superblock flags, which a killed
    writer leaves and without which HDF5 refuses any open but an SWMR reader's, are ignored: a read-only
    open leaves them in the file, a read-write one clears them when it closes (``h5clear -s``). With
    skip_eof_check, a file shorter than the end its superblock records (truncated by a full disk) opens
    too, and reads as zeros past its real end (HDF5's sec2 driver).

    What h5py lacks: these are the file access properties "clear_status_flags" and "skip_eof_check",
    which HDF5 (since 1.10) defines for h5clear and sets only through its generic H5Pset; h5py wraps the
    typed H5Pset_* calls only, and exposes neither the flags nor a way to clear them. So H5Pset is
    called here through ctypes, in the libhdf5 that h5py loaded (under h5py's lock on HDF5)."""
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_libver_bounds(h5py.h5f.LIBVER_LATEST, h5py.h5f.LIBVER_LATEST)
    if rdcc_nbytes is not None:
        cache = list(fapl.get_cache())
        cache[2] = rdcc_nbytes
        fapl.set_cache(*cache)
    for name, on in ((b"clear_status_flags", True), (b"skip_eof_check", skip_eof_check)):
        with phil:
            done = _H5Pset(fapl.id, name, ctypes.byref(ctypes.c_bool(on)))
        if done < 0:
            raise RuntimeError(f"this HDF5 ({h5py.version.hdf5_version}) has no file access property {name.decode()}")
    return fapl
