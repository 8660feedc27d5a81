"""Taichi runtime: one `ti.init` per (arch, precision, threads, calling thread) setting.

Called only by the simulation thread. Re-initialising with other settings invalidates every field
made before; `generation()` lets a Simulator notice that and refuse to step.
"""
from __future__ import annotations

import os
import threading

import taichi as ti

from mixerlab.settings.config import ConfigError

_current: tuple | None = None
_generation = 0


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity, which taskset and cgroups narrow), else all."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def init(arch: str = "cpu", precision: str = "float32", threads: int = 0) -> int:
    """Initialise Taichi if these settings differ from the running ones (threads 0: usable_cores());
    return the generation."""
    global _current, _generation
    threads = threads or usable_cores()
    wanted = (arch, precision, threads, threading.get_ident())  # Taichi makes fields only on its init thread
    if wanted == _current:
        return _generation
    fp = ti.f64 if precision == "float64" else ti.f32
    ti_arch = getattr(ti, arch)
    # IEEE arithmetic (fast_math off): with Taichi's fast math LLVM may reassociate, contract and
    # assume no inf/NaN, so a result depends on how a loop was optimised (a serialised loop gave
    # other last bits than the thread pool) and the NaN/inf guards are not sure to survive.
    # Measured cost: about 5 % of a step.
    # Taichi's control-flow-graph passes (cfg_optimization) are off: LLVM's own passes do that work
    # again, and without them a mesh Simulator of the smoke scene builds in 16 s instead of 47-52 s
    # cold, a box one in 13.6 s instead of 15.2, at the same step rate within noise and with the
    # same bits (docs/PERFORMANCE.md, "Compile time", 2026-12-22).
    ti.init(arch=ti_arch, default_fp=fp, default_ip=ti.i32, cpu_max_num_threads=threads,
            log_level=ti.WARN, offline_cache=True, fast_math=False, cfg_optimization=False)
    got = ti.lang.impl.current_cfg().arch
    if got != ti_arch and not (arch == "cpu" and got in (ti.x64, ti.arm64)):
        _current = None
        raise ConfigError(f"'numerics.arch' = '{arch}': not available on this machine (Taichi fell back to {got.name}); use 'cpu'")
    _current = wanted
    _generation += 1
    return _generation


def generation() -> int:
    """Counts ti.init calls made here; fields from an older generation are gone."""
    return _generation
