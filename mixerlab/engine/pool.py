"""Field sets kept for the next Simulator of the same shapes.

Taichi compiles a kernel for the very fields it is handed (their objects are the template key), so
every Simulator with fields of its own compiles every kernel again: about 3 s with a box blade,
about 40 s with a mesh impeller on the smoke scene (benchmarks/compile_time.py, docs/PERFORMANCE.md).
A Simulator that is closed or garbage-collected gives its fields here instead of freeing them; the next one whose key (the
Taichi generation, every field shape and dtype, and the flags compiled into the kernels) is the
same takes them, zeroed, and its kernels are already compiled. At most KEEP sets and KEEP_BYTES
are kept; the rest are freed when a set is next taken (Taichi frees fields on its own thread only).
Kept sets are memory the lab's budget for its simulators (lab/scenes.py) does not count.
"""
from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Callable

import numpy as np
import taichi as ti

from mixerlab.engine import bulk, runtime

KEEP = 8  # a pool of 3 lost 15 of the 79 in-process field sets a CI run built to eviction (docs/PERFORMANCE.md)
KEEP_BYTES = 512 * 2**20


@dataclass(eq=False)
class FieldSet:
    """One tree of fields (ti.FieldsBuilder's), the Model and State objects that hold them, the Taichi
    generation that made them and their size [bytes]."""

    tree: object
    model: object
    state: object
    generation: int = 0
    nbytes: int = 0


_free: OrderedDict[tuple, FieldSet] = OrderedDict()  # oldest first
_to_destroy: list[FieldSet] = []
_lock = threading.Lock()


def take(key: tuple, build: Callable[[], FieldSet]) -> FieldSet:
    """A kept set of this key (key[0] is the Taichi generation) with every field zeroed, as a new
    one is, else build(). Called on Taichi's thread: frees the sets given up since."""
    with _lock:
        found = _free.pop(key, None)
        doomed, _to_destroy[:] = list(_to_destroy), []
    for old in doomed:
        if old.generation == runtime.generation():  # after a ti.init its fields are gone already
            old.tree.destroy()
    if found is None:
        fs = build()
        fs.generation = key[0]
        fs.nbytes = sum(_nbytes(f) for f in _fields(fs.model) + _fields(fs.state))
        return fs
    bulk.zero(found, tuple(_fields(found.model) + _fields(found.state)))
    return found


def give(key: tuple, fs: FieldSet) -> None:
    """Keep fs for the next take(key): from close() and a Simulator's finalizer (on any thread)."""
    with _lock:
        if fs.generation != runtime.generation() or fs.nbytes > KEEP_BYTES or key in _free:
            _to_destroy.append(fs)
            return
        _free[key] = fs
        while len(_free) > KEEP or sum(s.nbytes for s in _free.values()) > KEEP_BYTES:
            _to_destroy.append(_free.popitem(last=False)[1])


def _fields(holder) -> list:
    """Every Taichi field of a Model, State or their mesh parts (nested holders included)."""
    found = []
    for value in vars(holder).values():
        if isinstance(value, ti.Field):
            found.append(value)
        elif hasattr(value, "__dict__") and any(isinstance(v, ti.Field) for v in vars(value).values()):
            found.extend(_fields(value))
    return found


def _nbytes(f) -> int:
    per = 8 if f.dtype in (ti.f64, ti.i64) else 4
    return int(np.prod(f.shape)) * per * getattr(f, "n", 1) * getattr(f, "m", 1)
