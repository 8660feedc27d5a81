"""What a tripped stability guard says: the particle, where and when, what it overlaps, and what to try."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixerlab.kernels import status as st
from mixerlab.model.geometry import Blade, MeshImpeller
from mixerlab.model.scene import Scene


@dataclass(frozen=True)
class Readback:
    """What a diagnosis reads of a Simulator, as numpy in its slot order: the kernels' status field
    (kernels/status.py); x [m] and v [m/s] (N, 3); ids (N,) each slot's scene index; rows (N, K) and
    rows_n (N,) the current half neighbour lists; t [s], steps, dt [s], t_c [s]; domain (lo, hi) [m];
    max_overlap, the largest overlap / contact diameter of the window."""

    scene: Scene
    status: np.ndarray
    x: np.ndarray
    v: np.ndarray
    ids: np.ndarray
    rows: np.ndarray
    rows_n: np.ndarray
    t: float
    steps: int
    dt: float
    t_c: float
    domain: tuple[np.ndarray, np.ndarray]
    max_overlap: float


def diagnose(rb: Readback, speed_limit: float) -> str:
    """The one-line diagnosis of a tripped guard: what, where, when, and what to try."""
    flags = int(rb.status[st.FLAGS])
    k = int(rb.status[st.PARTICLE])
    x, v = rb.x, rb.v
    pid = int(rb.ids[k]) if 0 <= k < len(rb.ids) else -1
    where = (f"particle {pid} at x={np.array2string(x[k], precision=5)} m, v={np.array2string(v[k], precision=4)} m/s"
             if pid >= 0 else "a particle")
    when = f"t={rb.t:.6g} s (step {rb.steps})"
    steps_per_contact = rb.t_c / rb.dt
    if flags & st.NON_FINITE:
        return (f"non-finite state: {where} at {when}; try a smaller numerics.dt_fraction "
                f"(dt = {rb.dt:.3g} s = t_c/{steps_per_contact:.1f})")
    if flags & st.OUTSIDE:
        lo, hi = rb.domain
        return (f"escaped particle: {where} left the domain {lo.round(4).tolist()}..{hi.round(4).tolist()} m "
                f"at {when}; try a smaller dt, a lower rpm or a larger blade clearance")
    if flags & st.OVERLAP:
        return (f"overlap guard: {where} overlaps {overlap_partner(rb, k)} by {100 * rb.max_overlap:.1f} % of the contact diameter "
                f"(limit {100 * rb.scene.overlap_limit:.0f} %) at {when}; the contacts are too soft for the "
                f"load: try a lower rpm, a larger blade clearance or a stiffer k_n with a smaller dt")
    if flags & st.SPEED:
        return (f"speed guard: {where} is faster than {speed_limit:.3g} m/s at {when}; "
                f"try a smaller dt, a lower rpm or a larger blade clearance")
    return f"status flags {flags} at {when}"


def overlap_partner(rb: Readback, k: int) -> str:
    """What slot-k particle overlaps most: a neighbour, the floor, the shell, the lid, else the impeller."""
    r, x = rb.scene.radius[rb.ids], rb.x
    rows, rows_n = rb.rows, rb.rows_n
    used = np.arange(rows.shape[1])[None, :] < rows_n[:, None]
    nbr = np.concatenate([rows[k, :rows_n[k]], np.nonzero((used & (rows == k)).any(axis=1))[0]])
    reach = r[k] + r[nbr]
    pair = (reach - np.linalg.norm(x[nbr] - x[k], axis=1)) / reach if len(nbr) else np.zeros(0)
    sc, d = rb.scene, 2 * r[k]
    candidates = {"the floor": (r[k] - x[k, 2]) / d if sc.floor else -1.0}
    if sc.shell is not None:
        candidates["the shell"] = (np.hypot(x[k, 0], x[k, 1]) + r[k] - sc.shell.radius) / d
        if sc.shell.lid:
            candidates["the lid"] = (x[k, 2] + r[k] - sc.shell.height) / d
    if len(pair):
        candidates[f"particle {int(rb.ids[nbr[np.argmax(pair)]])}"] = float(pair.max())
    name, value = max(candidates.items(), key=lambda kv: kv[1])
    if value < 0.5 * rb.scene.overlap_limit and isinstance(sc.impeller, (Blade, MeshImpeller)):
        return "the blade" if isinstance(sc.impeller, Blade) else "the impeller mesh"
    return name
