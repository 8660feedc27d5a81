"""Simulator: builds Model, State and Control fields from a Scene and steps them with the kernels.

    sim = Simulator(scene_or_config)
    sim.step(1000); frame = sim.frame(); sim.set_rpm(60); sim.diagnostics()

Model is fixed at build (radii, masses, grid, walls); State changes every step (x, v, omega,
neighbour lists, contact history); Control holds what a slider moves (rpm, impeller angle).
Only the thread that built a Simulator may call it (Taichi is single-threaded).
"""
from __future__ import annotations

import math
import time
import weakref

import numpy as np
import taichi as ti

from mixerlab.engine import bulk, pool, runtime
from mixerlab.model.budget import CELLS_LEAST, MAX_CELLS, capacity, neighbour_slots
from mixerlab.engine.diagnosis import Readback, diagnose, overlap_partner
from mixerlab.engine.errors import SimulationError
from mixerlab.engine.fields import Control, MeshModel, MeshSlots, Model, Partners, State, WallForces, load_constants, wall_kinds
from mixerlab.engine.phase_clock import PhaseClock
from mixerlab.engine.readout import Readout
from mixerlab.settings.config import Config, ConfigError
from mixerlab.kernels import neighbours
from mixerlab.kernels import step as kernels_step
from mixerlab.kernels import status as st
from mixerlab.model.geometry import Blade, Disc, MeshImpeller
from mixerlab.model.mesh import build_grid
from mixerlab.model.scene import Scene

# Scenes of fewer particles on one thread (or the machine's choice) run every loop on the calling
# thread: handing a loop to the thread pool costs about 65 us here, more than such a loop's work
# (600 particles: 10 900 steps/s serial, 3 600 on a one-thread pool). Larger scenes always use the
# pool: a serial loop of the step kernel runs ~1.4x slower (measured). With IEEE arithmetic
# (runtime.py) both compile to the same results, bit for bit (tests/test_determinism.py).
SERIAL_BELOW = 1500
# A serial scene runs up to this many steps in one launch (kernels_step.serial_steps): the launch
# itself (Taichi's argument handling in Python) costs more than a 600-particle step's work.
SERIAL_BATCH = 2048


class Simulator(Readout):
    """Steps a Scene (or the filled mixer of a Config) on Taichi. See the module docstring."""

    def __init__(self, scene_or_config: Scene | Config, *, arch: str | None = None,
                 precision: str | None = None, threads: int | None = None):
        if isinstance(scene_or_config, Config):
            num = scene_or_config.numerics
            arch, precision = arch or num.arch, precision or num.precision
            threads = num.threads if threads is None else threads
            scene = Scene.from_config(scene_or_config)
        else:
            scene = scene_or_config
        scene.check()
        self.scene = scene
        self.precision = precision or "float32"
        self.arch = arch or "cpu"
        self.dt = scene.time_step()
        self.t_c = scene.collision_time()
        self._generation = runtime.init(self.arch, self.precision, threads or 0)
        self.serial = self.arch == "cpu" and (threads or 0) <= 1 and scene.n < SERIAL_BELOW
        self.fp = ti.f64 if self.precision == "float64" else ti.f32
        self.friction = scene.friction
        self.plates = scene.impeller.plates if isinstance(scene.impeller, Blade) else 0
        self.control = Control(scene.rpm, scene.direction, scene.angle)
        self.t = 0.0
        self.steps = 0
        self.labels = scene.labels.copy()
        self._initial_speed = float(np.sqrt((scene.v**2).sum(axis=1)).max())  # [m/s], for the speed guard
        self._ids = np.arange(scene.n)  # slot k holds the particle scene index ids[k] (numbered by cell below)
        self._rebuilds = 0
        self._wall_seconds = 0.0
        self._wall_steps = 0
        self._work_taken = 0.0  # [J] and the overlap maximum the per-particle fields were reset from
        self._overlap_taken = 0.0
        self._means_step = 0  # the step of the last take_impeller_means
        self._old_slots = None  # after a reorder, until the next build: each slot's number in the lists
        self._wall_forces = None  # the per-phase profile's scratch (WallForces), made by its first step
        self._grid(scene)
        if isinstance(scene.impeller, MeshImpeller):  # triangles near a centre: those within r_max + skin
            self._mesh_grid = build_grid(scene.impeller.mesh, float(scene.radius.max()) + scene.skin)
        self._allocate(scene.max_neighbours or neighbour_slots(float(scene.radius.min()), float(scene.radius.max()), scene.skin))
        self._ids = self._cell_order(scene.x.astype(self._np_fp).astype(np.float64))  # as _reorder would: no field copied
        self._load_model(scene)
        self._load_state(scene.x, scene.v, scene.omega)
        self.rebuild_lists()
        self._refuse_overlapping_start()

    def _refuse_overlapping_start(self) -> None:
        """A start overlapping beyond the overlap guard (with a particle or a wall) would explode,
        since the springs release the stored energy at once: refuse it. The probing force pass
        leaves no trace (history, work, angular impulse and flags are cleared)."""
        s = self.state
        self._force_pass()
        worst = self.take_max_overlap()
        k = int(s.status[st.PARTICLE])
        mesh = [f"mesh.{name}" for name in MeshSlots.PER_PARTICLE] if isinstance(self.scene.impeller, MeshImpeller) else []
        bulk.fill(s, dict.fromkeys(["xi", "xi_wall", "work", "angular_impulse", *mesh], 0))
        s.status[st.FLAGS] = 0
        s.status[st.PARTICLE] = st.NO_PARTICLE
        if worst > self.scene.overlap_limit:
            partner = overlap_partner(self._readback(), k)
            raise ConfigError(
                f"scene: particle {int(self._ids[k])} overlaps {partner} by {100 * worst:.1f} % of the contact diameter "
                f"at the start (limit {100 * self.scene.overlap_limit:.0f} %, overlap_limit): give a non-overlapping packing")

    # ----- build ---------------------------------------------------------------------------
    def _grid(self, scene: Scene) -> None:
        """Cells of at least the list cutoff 2 r_max + skin, enlarged so a huge domain stays under
        MAX_CELLS (larger cells stay correct, only slower)."""
        lo, hi = scene.domain()
        self.domain = (lo, hi)
        cutoff = 2.0 * float(scene.radius.max()) + scene.skin
        self.cell = max(cutoff, float(np.prod(hi - lo) / MAX_CELLS) ** (1 / 3))
        self.dims = np.maximum(np.ceil((hi - lo) / self.cell).astype(int), 1)

    def _allocate(self, slots: int) -> None:
        """The fields for `slots` neighbours a particle, with room for capacity(n) particles and
        capacity(cells, CELLS_LEAST) cells: a kept set of the same shapes (engine/pool.py, its kernels compiled
        already), else new ones."""
        n, cells, imp = capacity(self.scene.n), capacity(int(np.prod(self.dims)), CELLS_LEAST), self.scene.impeller
        walls_kind, mesh = wall_kinds(self.scene), isinstance(imp, MeshImpeller)
        mesh_shapes = ()
        if mesh:
            mesh_shapes = (imp.mesh.closed, *(np.shape(getattr(imp.mesh, attr)) for attr, _ in MeshModel._ARRAYS.values()),
                           np.shape(self._mesh_grid.start), np.shape(self._mesh_grid.items))

        def build() -> pool.FieldSet:
            fb = ti.FieldsBuilder()
            partners = Partners(fb, n, self.fp)
            model = Model(fb, partners, self.fp, self.friction, self.scene.guards, walls_kind, self.serial)
            state = State(fb, partners, n, slots, 3 + self.plates, cells, self.friction, self.fp)
            if mesh:
                model.mesh = MeshModel(imp.mesh, self._mesh_grid, self.fp, fb)
                state.mesh = MeshSlots(n, self.fp, fb=fb)
            return pool.FieldSet(fb.finalize(), model, state)

        key = (self._generation, n, slots, 3 + self.plates, cells, str(self.fp), self.friction, self.scene.guards,
               walls_kind, self.serial, mesh_shapes)
        fields = pool.take(key, build)
        self.model, self.state = fields.model, fields.state
        self._release = weakref.finalize(self, pool.give, key, fields)
        if mesh:
            self.model.mesh.load(imp.mesh, self._mesh_grid)

    def _load_model(self, scene: Scene) -> None:
        ids = self._ids
        m, r = scene.mass[ids], scene.radius[ids]
        md = self.model
        per = {"radius": r, "mass": m, "inv_mass": 1.0 / m, "inv_inertia": 1.0 / (0.4 * m * r * r)}
        self._write(md, {name: a.astype(self._np_fp) for name, a in per.items()})
        load_constants(self.model, self.scene, self.domain, self.cell, self.dims)

    def _load_state(self, x, v, omega) -> None:
        ids = self._ids
        s = self.state
        self._write(s, {name: a[ids].astype(self._np_fp) for name, a in (("x", x), ("v", v), ("omega", omega))})
        s.status.fill(0)
        s.status[st.PARTICLE] = st.NO_PARTICLE

    @property
    def _np_fp(self):
        return np.float64 if self.precision == "float64" else np.float32

    # ----- neighbour lists ----------------------------------------------------------------
    @property
    def list_buffer(self) -> int:
        """Which of the two Verlet-list buffers the step kernel reads now."""
        return self._rebuilds % 2

    def rebuild_lists(self) -> None:
        """Bin particles and build fresh Verlet lists, carrying contact history over."""
        if self.scene.reorder_every and self._rebuilds and self._rebuilds % self.scene.reorder_every == 0:
            self._reorder()
        self._rebuilds += 1
        md, s = self.model, self.state
        renumbered = self._old_slots is not None
        if renumbered:
            self._write(s, {"old_slot": self._old_slots})
        if self.serial:  # the same kernels' loops in the one kernel a serial scene compiles
            self._serial_launch(0, kernels_step.REBUILD_FIRST, int(renumbered))
        else:
            neighbours.bin_particles(md, s)
            s.status[st.NEIGHBOURS_NEEDED] = 0
            neighbours.build_lists(md, s, self.list_buffer, int(renumbered))
            neighbours.build_reverse(md, s, self.list_buffer)
        self._grow_on_overflow()  # grows the lists and comes back here (old_slot still wanted)
        self._old_slots = None

    def _build_reverse(self) -> None:
        """Where each particle is the partner, from the current lists; grows them on overflow."""
        if self.serial:
            self._serial_launch(0, kernels_step.REVERSE_FIRST)
        else:
            neighbours.build_reverse(self.model, self.state, self.list_buffer)
        self._grow_on_overflow()

    def _grow_on_overflow(self) -> None:
        """After a list build: on NEIGHBOUR_OVERFLOW, clear it and grow the lists to the count needed."""
        s = self.state
        status = s.status.to_numpy()
        if status[st.FLAGS] & st.NEIGHBOUR_OVERFLOW:
            s.status[st.FLAGS] = int(status[st.FLAGS]) & ~st.NEIGHBOUR_OVERFLOW
            self._grow(int(status[st.NEIGHBOURS_NEEDED]))

    def _grow(self, needed: int) -> None:
        """Reallocate the neighbour lists with room for `needed` partners, keeping all state."""
        saved = self._state_arrays()
        slots = math.ceil(1.25 * needed)
        self._release()
        self._allocate(slots)
        self._load_model(self.scene)
        self._restore(saved)
        self._rebuilds -= 1
        self.rebuild_lists()

    def _reorder(self) -> None:
        """Renumber particles by cell (then by scene index) so neighbours sit close in memory.

        The particle arrays are permuted here; the lists keep the old numbers until the build
        that follows, which finds each pair's spring through old_slot (new slot -> old slot)."""
        s = self.state
        perm = self._cell_order(self._read(s, "x")["x"].astype(np.float64))
        if np.array_equal(perm, np.arange(len(perm))):
            return
        names = ["x", "v", "omega", "x_ref", "worst", "work", "angular_impulse"]
        names += ["xi_wall", "wall_touch"] if self.friction else []  # not the frictionless scene's one-row stand-ins
        if isinstance(self.scene.impeller, MeshImpeller):
            names += [f"mesh.{name}" for name in MeshSlots.PER_PARTICLE]
        self._write(s, {name: a[perm] for name, a in self._read(s, *names).items()})
        self._ids = self._ids[perm]
        self._load_model(self.scene)
        old = perm if self._old_slots is None else self._old_slots[perm]  # lists still numbered before a pending renumbering
        self._old_slots = old.astype(np.int32)

    def _cell_order(self, x: np.ndarray) -> np.ndarray:
        """The permutation of particles at x [m] (the fields' order) by cell, row-major, then scene index."""
        cell = np.clip(np.floor((x - self.domain[0]) / self.cell).astype(np.int64), 0, self.dims - 1)
        key = (cell[:, 2] * self.dims[1] + cell[:, 1]) * self.dims[0] + cell[:, 0]
        return np.lexsort((self._ids, key))

    # ----- stepping -----------------------------------------------------------------------
    def impeller_args(self) -> tuple:
        """(dt [s], spin [rad/s], cos and sin of the impeller angle): the step kernel's arguments."""
        c = self.control
        return self.dt, c.spin, math.cos(c.angle), math.sin(c.angle)

    def _force_pass(self) -> None:
        """Particle-particle and wall forces and torques into state.force / state.torque, by the
        kernel that steps this scene (run with move = 0), so that no other one is compiled."""
        dt, spin, cos_a, sin_a = self.impeller_args()
        if self.serial:
            self._serial_launch(1, kernels_step.STEPS_ONLY, trig=np.array([(cos_a, sin_a)], dtype=self._np_fp), move=0)
        else:
            kernels_step.step(self.model, self.state, self.list_buffer, dt, spin, cos_a, sin_a, 0.0, 0)

    def _profiled_force_pass(self, clock: PhaseClock) -> None:
        """_force_pass as three launches, timed apart: the first pass, the walls, the reverse pairs."""
        md, s = self.model, self.state
        dt, spin, cos_a, sin_a = self.impeller_args()
        if self._wall_forces is None:
            self._wall_forces = WallForces(capacity(self.scene.n), self.fp)
        kernels_step.profile_pairs(md, s, self.list_buffer, dt)
        clock.lap("pairs")
        kernels_step.profile_walls(md, s, dt, spin, cos_a, sin_a, self._wall_forces)
        clock.lap("walls")
        kernels_step.profile_gather(md, s, self._wall_forces)
        clock.lap("pairs")

    def close(self) -> None:
        """Free the fields."""
        if self._wall_forces is not None:
            self._wall_forces.free()
        super().close()

    def step(self, n: int = 1, timings: dict | None = None) -> None:
        """Advance n time steps. Raises SimulationError (with a diagnosis) if a guard trips.

        With `timings` (a dict), each phase is launched apart and synchronised, with the same
        arithmetic, and its wall time [s] added under 'pairs' (the first pass and the reverse pairs),
        'walls', 'integrate' (with the guard read-back) and 'neighbours'.
        """
        if runtime.generation() != self._generation:
            raise SimulationError("Taichi was re-initialised with other settings since this Simulator was built: build it again")
        clock = PhaseClock(timings)
        speed_limit = self.speed_limit()
        start = time.perf_counter()
        if self.serial and timings is None:  # a ramp's single steps too: one step kernel to compile, not two
            self._serial_steps(n, speed_limit)
        else:
            for _ in range(n):
                self._one_step(speed_limit, timings, clock)
        ti.sync()
        self._wall_seconds += time.perf_counter() - start
        self._wall_steps += n

    def _one_step(self, speed_limit: float, timings: dict | None, clock: PhaseClock) -> None:
        """One launch of the step kernel (or, with `timings`, of its phases), then the flags."""
        if timings is None:
            kernels_step.step(self.model, self.state, self.list_buffer, *self.impeller_args(), speed_limit, 1)
        else:
            self._profiled_force_pass(clock)
            kernels_step.integrate(self.model, self.state, self.dt, speed_limit)
        self.control.angle += self.control.spin * self.dt
        self._count_steps(1, speed_limit, clock)

    def _serial_steps(self, n: int, speed_limit: float) -> None:
        """n steps of a serial scene, up to SERIAL_BATCH a launch (kernels_step.serial_steps, which
        rebuilds the lists itself but at a re-sort), each launch ending early at a flag: the same
        steps, angles, rebuilds and flags as n launches of `step`."""
        c, clock = self.control, PhaseClock(None)
        while n > 0:
            k = min(n, SERIAL_BATCH)
            angles = [c.angle]
            for _ in range(k):
                angles.append(angles[-1] + c.spin * self.dt)
            trig = np.array([(math.cos(a), math.sin(a)) for a in angles[:k]], dtype=self._np_fp)
            done = 0
            while done < k:
                ran, built = self._serial_launch(k - done, kernels_step.STEPS_ONLY, trig=trig[done:],
                                                 speed_limit=speed_limit)
                done += ran
                c.angle = angles[done]
                if built:
                    self._rebuilds += built
                    self._grow_on_overflow()
                self._count_steps(ran, speed_limit, clock)
            n -= k

    def _serial_launch(self, steps: int, first: int, renumbered: int = 0, trig=None, speed_limit: float = 0.0,
                       move: int = 1) -> tuple[int, int]:
        """One launch of kernels_step.serial_steps from the current list buffer; (steps, rebuilds) done."""
        if trig is None:
            trig = np.zeros((1, 2), self._np_fp)
        ran, built = kernels_step.serial_steps(self.model, self.state, self.list_buffer, trig, steps, self.dt,
                                               self.control.spin, speed_limit, move, self._rebuilds,
                                               self.scene.reorder_every, first, renumbered)
        return int(ran), int(built)

    def _count_steps(self, ran: int, speed_limit: float, clock: PhaseClock) -> None:
        """After `ran` steps: the step count and time, then the flags: an error raises SimulationError
        with its diagnosis, REBUILD_DUE rebuilds the lists."""
        s = self.state
        self.steps += ran
        self.t = self.steps * self.dt
        flags = s.status[st.FLAGS]
        clock.lap("integrate")
        if flags & st.ERRORS:
            raise SimulationError(diagnose(self._readback(), speed_limit))
        if flags & st.REBUILD_DUE:
            s.status[st.FLAGS] = flags & ~st.REBUILD_DUE
            self.rebuild_lists()
            clock.lap("neighbours")

    def _readback(self) -> Readback:
        """The state a diagnosis reads (engine/diagnosis.py), as numpy."""
        s, b = self.state, self.list_buffer
        x, v, nbr, nbr_n = self._read(s, "x", "v", "nbr", "nbr_n").values()
        return Readback(self.scene, s.status.to_numpy(), x, v, self._ids, nbr[b], nbr_n[b], self.t, self.steps, self.dt,
                        self.t_c, self.domain, self.max_overlap())

    def forces(self) -> tuple[np.ndarray, np.ndarray]:
        """Force [N] and torque [N m] on each particle (scene order) at the current state, without stepping.

        Note: evaluating forces advances the tangential springs as a step would.
        """
        self._force_pass()
        order = self._scene_order()
        force, torque = self._read(self.state, "force", "torque").values()
        return force[order], torque[order]

    def neighbour_rows(self, brute_force: bool = False) -> list[np.ndarray]:
        """Each particle's Verlet-list partners (scene indices, sorted; both particles of a pair),
        from the cell list or, for tests, rebuilt by the O(N^2) twin (which drops the contact history)."""
        s = self.state
        if brute_force:
            neighbours.brute_force_lists(self.model, s, self.list_buffer)
            s.xi.fill(0)
            s.touch.fill(-1)
            self._build_reverse()
        nbr, nbr_n = (a[self.list_buffer] for a in self._read(s, "nbr", "nbr_n").values())
        rows, slots = np.nonzero(np.arange(nbr.shape[1])[None, :] < nbr_n[:, None])
        a, b = self._ids[rows], self._ids[nbr[rows, slots]]
        owner, partner = np.concatenate([a, b]), np.concatenate([b, a])
        order = np.lexsort((partner, owner))
        owner, partner = owner[order], partner[order]
        return np.split(partner, np.cumsum(np.bincount(owner, minlength=self.scene.n))[:-1])

    def _scene_order(self) -> np.ndarray:
        order = np.empty_like(self._ids)
        order[self._ids] = np.arange(len(self._ids))
        return order

    def speed_limit(self) -> float:
        """Speed guard [m/s]: the scene's, else 10 x the largest of the impeller tip speed (at the
        current rpm), the free-fall speed over the domain height and the fastest initial particle."""
        if self.scene.speed_limit is not None:
            return self.scene.speed_limit
        sc = self.scene
        lo, hi = self.domain
        tip = sc.impeller.radius if isinstance(sc.impeller, Disc) else getattr(sc.impeller, "tip_radius", 0.0)
        fall = math.sqrt(2.0 * float(np.linalg.norm(sc.gravity)) * float(hi[2] - lo[2]))
        return 10.0 * max(abs(self.control.spin) * tip, fall, self._initial_speed, 0.1)
