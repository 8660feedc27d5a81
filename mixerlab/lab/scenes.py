"""Building, settling, resetting and switching the lab's scenes: one Simulator per impeller kind,
the settled bed kept for reset, and the bed carried across an impeller switch (a blade or mesh that
appears in a bed that grew into its place first makes room)."""
from __future__ import annotations

import logging
import math
import time

import numpy as np

from mixerlab.engine.simulator import Simulator
from mixerlab.model.budget import memory_bytes
from mixerlab.model.geometry import MESH_KIND, Blade, MeshImpeller, impeller_for, mesh_file, shipped_mesh_scale
from mixerlab.model.scene import Scene
from mixerlab.protocol.schedule import Schedule
from mixerlab.settings.presets import MESH_DIR
from mixerlab.settings.errors import ConfigError
from mixerlab.settings.config import COLOURINGS, Config, dt_fraction_of

log = logging.getLogger(__name__)

# the lab's impeller menu: the analytic impellers and the shipped meshes (in mm), by name (the config's
# impeller types are settings.config.IMPELLERS)
LAB_IMPELLERS = ("blade", "disc", *(f"{MESH_KIND}{p.stem}" for p in sorted(MESH_DIR.glob("*.stl"))))


def lab_kind(config: Config) -> str:
    """The lab's name of config's impeller: blade, disc, mesh:NAME for a shipped mesh at the scale and
    place the lab gives it (shipped_mesh_scale), else mesh (the preset's own); no impeller: the blade."""
    imp = config.impeller
    if imp.type == "mesh":
        path = mesh_file(imp.mesh_path)
        scale = shipped_mesh_scale(config.shell.radius_m)
        shipped = path.parent == MESH_DIR and path.suffix == ".stl" and math.isclose(imp.mesh_scale, scale) and not any(
            (imp.mesh_offset_x_m, imp.mesh_offset_y_m, imp.mesh_offset_z_m))
        return f"{MESH_KIND}{path.stem}" if shipped else "mesh"
    return imp.type if imp.type in ("blade", "disc") else "blade"


class SceneKeeper:
    """The scenes of the Controller's loop (see lab/controller.py); loop thread only."""

    # ----- build, settle, reset, switch ----------------------------------------------------
    def _new_sim(self, scene: Scene, config: Config) -> Simulator:
        num = config.numerics
        sim = Simulator(scene, arch=num.arch, precision=num.precision, threads=num.threads)
        sim.dt = self.dt_fraction * sim.t_c
        return sim

    def _build(self, config: Config) -> None:
        """Build the scene of config, settle it (or load the cached bed) and start running.

        The first build takes rpm, impeller and time step from config; a rebuild keeps the ones
        chosen since (the bed settles with the preset's impeller, then switches). The new scene
        and its Simulator are made before the old ones are freed: when that raises (ConfigError:
        the scene cannot be filled, or the Simulator refuses it) the old scene is kept, in the
        phase it was in (unless other numerics settings re-initialised Taichi, freeing its fields)."""
        first = self.sim is None
        phase = self.phase
        self.phase = "building"
        self.warning = ""
        self._publish(force=True)
        start = time.perf_counter()
        preset_kind = lab_kind(config)
        wanted = preset_kind if first else self.impeller
        if first:
            self.dt_fraction = dt_fraction_of(config)
        try:
            scene = Scene.from_config(config).replace(impeller=impeller_for(config, preset_kind))
            sim = self._new_sim(scene, config)
        except Exception:
            self.phase = phase
            raise
        if phase == "error":
            self.paused = False  # a fresh scene starts running
        self._free()
        self.config = config
        self.impeller = preset_kind
        self._sims = {preset_kind: sim}
        self.sim = sim
        self._bed = None
        self._geometry_id += 1
        self._t = 0.0
        self._revs = 0.0
        self._labels = dict.fromkeys(COLOURINGS)
        self._curve = ([], [], [])
        self._frame_cache = None
        self._step_wall = None
        self._rate.reset()
        self.timings["build_s"] = time.perf_counter() - start
        self._settle()
        if wanted != self.impeller and self.phase in ("running", "paused"):
            self._switch(wanted)

    def _settle(self) -> None:
        sim, config = self.sim, self.config
        start = time.perf_counter()
        bed = None
        if self.bed_cache is not None and self.impeller == config.impeller.type:
            from mixerlab.io import bedcache
            bed = bedcache.load_bed(self.bed_cache, config)
        if bed is not None:
            bed.restore(sim)
            self._t = sim.t
            self.timings["settle_source"] = "cache"
        else:
            self.phase = "settling"
            sim.set_rpm(0.0)
            end = Schedule.from_config(config, sim.dt).settle_end
            while sim.steps < end and not self._stop.is_set():
                req = self._take()
                self._requeue(req)  # everything waits for the bed
                if "rebuild" in req:  # abandon this bed for the new scene
                    return
                self._chunk(min(self._chunk_steps, end - sim.steps), ramp=False)
                if self.phase == "error":
                    return
                self._publish()
            if self._stop.is_set():
                return
            self.timings["settle_source"] = "settled"
            if self.bed_cache is not None and self.impeller == config.impeller.type:
                from mixerlab.io import bedcache
                from mixerlab.protocol import Protocol
                frame = sim.frame()
                try:
                    bedcache.save_bed(self.bed_cache, config, sim, Protocol(config, sim).observables(frame))
                except Exception as exc:  # noqa: BLE001 - a cache that cannot be written is no reason to stop
                    log.warning("could not write the bed cache: %s", exc)
        self.timings["settle_s"] = time.perf_counter() - start
        self._bed = sim.save_state()
        self._bed_t = self._t
        self._start_running()

    def _start_running(self) -> None:
        self.sim.control.direction = self.direction
        if self.ramp_rpm_per_s <= 0:
            self.sim.set_rpm(self.rpm)  # else the rpm ramps up from the bed's rest in _chunk
        self.phase = "paused" if self.paused else "running"
        self._recolour()
        self._rate.reset()
        self._publish(force=True)

    def _reset(self) -> None:
        if self._bed is None:
            return
        start = time.perf_counter()
        arrays, meta = self._bed
        self._load_into(self.sim, arrays, meta)
        if self.phase == "error":
            self.paused = False  # the user reset a tripped run: go on from the bed
        self._t = self._bed_t
        self._revs = 0.0
        self.warning = ""
        self._step_wall = None
        self._start_running()
        self.timings["reset_s"] = time.perf_counter() - start

    def _load_into(self, sim: Simulator, arrays: dict, meta: dict) -> None:
        """load_state, with the wall-history slots fitted to this simulator's walls (a blade has
        3 + plates, a disc 3: plate slots are dropped or start empty)."""
        arrays = dict(arrays)
        have = arrays["xi_wall"]
        rows, slots = sim.state.xi_wall.shape  # rows: room for the particles (1 without friction)
        shape = (min(rows, sim.scene.n), slots, 3)
        if have.shape != shape:
            fitted = np.zeros(shape, have.dtype)
            if have.shape[0] == shape[0]:
                w = min(have.shape[1], shape[1])
                fitted[:, :w] = have[:, :w]
            arrays["xi_wall"] = fitted
        if isinstance(sim.scene.impeller, (Blade, MeshImpeller)):
            self.timings["blade_moved"] = _make_room(arrays, meta, sim.scene)
        sim.load_state(arrays, meta)

    def _switch(self, kind: str) -> None:
        if kind == self.impeller or self.sim is None:
            return
        start = time.perf_counter()
        arrays, meta = self.sim.save_state()
        target = self._sims.get(kind)
        built = target is None
        if built:
            try:
                scene = self.sim.scene.replace(impeller=impeller_for(self.config, kind))
                if isinstance(scene.impeller, (Blade, MeshImpeller)):  # built where the bed is now, made room in
                    self.timings["blade_moved"] = _make_room(arrays, meta, scene)
                    order = np.empty_like(arrays["ids"])
                    order[arrays["ids"]] = np.arange(len(order))
                    scene = scene.replace(x=np.asarray(arrays["x"], float)[order], v=np.zeros_like(scene.v),
                                          omega=np.zeros_like(scene.omega), angle=float(meta["angle"]))
                target = self._new_sim(scene, self.config)
            except ConfigError as exc:  # e.g. a mesh that does not fit this shell: keep the impeller there is
                self.warning = f"impeller {kind} refused: {exc}"
                self._publish(force=True)
                return
        self._sims[kind] = self._sims.pop(kind, target)  # the most recently used last
        self._load_into(target, arrays, meta)
        target.dt = self.dt_fraction * target.t_c
        target.control.direction = self.direction
        target.set_rpm(self.rpm if self.phase != "settling" else 0.0)
        self.sim = target
        self.impeller = kind
        self._geometry_id += 1
        self._step_wall = None
        self.timings["switch_s"] = time.perf_counter() - start
        self.timings["switch_built"] = built
        self._fit_memory()
        self._publish(force=True)  # the first snapshot of the new impeller is the state at the switch

    def _fit_memory(self) -> None:
        """Free the kept simulators of the other impellers, least recently used first, while all the
        kept ones' fields (model.budget's estimate) add up to more than memory_budget_bytes."""
        def fields(sim: Simulator) -> int:
            return memory_bytes(self.config, sim.scene.n)["fields"]

        while len(self._sims) > 1 and sum(map(fields, self._sims.values())) > self.memory_budget_bytes:
            oldest = next(k for k, sim in self._sims.items() if sim is not self.sim)
            self._sims.pop(oldest).close()


def impeller_intrusions(x: np.ndarray, radius: np.ndarray, impeller: Blade | MeshImpeller, angle: float,
                        tolerance: float = 0.0) -> np.ndarray:
    """Mask (N,) of spheres (centres x (N, 3) [m], radii (N,) [m]) that a blade or mesh impeller at
    `angle` [rad] would overlap by more than `tolerance` [m] (its `distance`)."""
    return impeller.distance(x, angle) < radius - tolerance


def _make_room(arrays: dict, meta: dict, scene: Scene) -> int:
    """Before a blade or mesh appears in a bed that grew into its place (after a disc, or a bed
    settled with another impeller): turn it to the angle that cuts the fewest spheres (of 180, or
    of 12 for a mesh, whose distance costs more), and lift those spheres onto a loose lattice above
    the bed, at rest, where they fall back in. Edits arrays/meta in place; returns how many moved."""
    blade = scene.impeller
    x = np.asarray(arrays["x"], float)
    r = scene.radius[np.asarray(arrays["ids"])]
    tol = 0.02 * 2.0 * float(r.mean())  # the contact law takes small overlaps in its stride
    angle = float(meta["angle"])
    hit = impeller_intrusions(x, r, blade, angle, tol)
    if not hit.any():
        return 0
    trials = angle + np.linspace(0.0, 2.0 * math.pi, 181 if isinstance(blade, Blade) else 13)[:-1]
    counts = [int(impeller_intrusions(x, r, blade, a, tol).sum()) for a in trials]
    best = int(np.argmin(counts))
    angle = float(trials[best])
    hit = impeller_intrusions(x, r, blade, angle, tol)
    meta["angle"] = angle
    if not hit.any():
        return 0
    # a square lattice of spacing 1.1 d_max inside the shell, layer on layer above everything
    d = 2.0 * float(r.max())
    spacing = 1.1 * d
    R = (scene.shell.radius if scene.shell is not None else float(np.abs(x[:, :2]).max())) - 0.6 * d
    g = np.arange(-R, R + 1e-12, spacing)
    gx, gy = np.meshgrid(g, g)
    keep = gx**2 + gy**2 <= R * R
    layer = np.stack([gx[keep], gy[keep]], axis=1)
    # lift clear of the impeller's top too, so no lifted sphere lands inside it
    z = max(float((x[:, 2] + r).max()), blade.top) + 0.6 * d
    spots = []
    while len(spots) < hit.sum():
        spots.extend(np.column_stack([layer, np.full(len(layer), z)]))
        z += spacing
    idx = np.nonzero(hit)[0]
    spots = np.asarray(spots[:len(idx)], dtype=x.dtype)
    for name in ("x", "v", "omega"):
        arrays[name] = np.array(arrays[name], copy=True)
    arrays["x"][idx] = spots
    arrays["v"][idx] = 0.0
    arrays["omega"][idx] = 0.0
    return int(len(idx))
