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
from dataclasses import dataclass

import numpy as np
import taichi as ti

from . import runtime
from .budget import MAX_CELLS, neighbour_slots
from .config import Config, ConfigError
from .frame import Frame
from .kernels import neighbours, walls
from .kernels import step as kernels_step
from .kernels import status as st
from .kernels.walls import BLADE, DISC, NONE, WALL_SIZE, WallKinds
from .scene import Blade, Disc, Scene
from .units import rpm_to_rad_s

# Scenes of fewer particles on one thread (or the machine's choice) run every loop on the calling
# thread: handing a loop to the thread pool costs about 65 us here, more than such a loop's work
# (600 particles: 10 900 steps/s serial, 3 600 on a one-thread pool). Larger scenes always use the
# pool: a serial loop of the step kernel runs ~1.4x slower (measured). With IEEE arithmetic
# (runtime.py) both compile to the same results, bit for bit (tests/test_determinism.py).
SERIAL_BELOW = 1500


class SimulationError(RuntimeError):
    """The run cannot go on; the message says what tripped, where, when, and what to try."""


def _field(fb: ti.FieldsBuilder, dtype, shape=(), vector: int = 0):
    """A field placed in `fb` (freed with it); shape () is a 0-d field."""
    f = ti.Vector.field(vector, dtype) if vector else ti.field(dtype)
    if shape:
        fb.dense({1: ti.i, 2: ti.ij, 3: ti.ijk}[len(shape)], shape).place(f)
    else:
        fb.place(f)
    return f


@ti.data_oriented
class Model:
    """Fixed at build. Per particle: radius (N,) [m]; mass, inv_mass (N,) [kg, 1/kg]; inv_inertia (N,)
    [1/(kg m^2)], I = 2/5 m r^2. 0-d: materials pp, pw (k_n [N/m], b_n, k_t [N/m], b_t, mu; b = 2 zeta sqrt(k), law.py);
    wall (walls.WALL_SIZE,) where the walls are [m]; gravity (3,) [m/s^2]; skin [m]; overlap_limit;
    grid_lo (3,) [m], grid_inv [1/m] and grid_dims (3,) (int) of the cell list; domain_lo/hi (3,) [m]
    the box a particle must stay in. Compiled into the kernels: friction, guards, walls (WallKinds),
    serial (every loop on the calling thread)."""

    def __init__(self, fb: ti.FieldsBuilder, n: int, fp, friction: bool, guards: bool, walls: WallKinds,
                 serial: bool):
        for name in ("radius", "mass", "inv_mass", "inv_inertia"):
            setattr(self, name, _field(fb, fp, (n,)))
        for name, size in (("pp", 5), ("pw", 5), ("wall", WALL_SIZE), ("gravity", 3), ("grid_lo", 3),
                           ("domain_lo", 3), ("domain_hi", 3)):
            setattr(self, name, _field(fb, fp, (), size))
        for name in ("skin", "overlap_limit", "grid_inv"):
            setattr(self, name, _field(fb, fp))
        self.grid_dims = _field(fb, ti.i32, (3,))
        self.friction, self.guards, self.walls, self.serial = friction, guards, walls, serial


@ti.data_oriented
class State:
    """Changes every step. x, v, omega, force, torque (N, 3) [m, m/s, rad/s, N, N m];
    x_ref (N, 3) positions at the last rebuild; half neighbour lists (each pair in one row) nbr (2, N, K),
    nbr_n (2, N) and their tangential springs xi (2, N, K, 3) [m] (double-buffered); where each
    particle is the partner, rev (N, K) and rev_n (N,), and each slot's place there rpos (N, K); the
    pair force and n x f delivered there, rf, rc (N, K, 3) [N];
    xi_wall (N, W, 3) [m] per wall slot; touch (N, ceil(K/32)), wall_touch (N,) int32 bits of the
    slots that touched at the last pass (kernels/contacts.py);
    cell list arrays; old_slot (N,) after a reorder, each slot's number in the lists until the next
    build; status (STATUS_SIZE,) int32. Per particle, so that no two threads write one
    place: touching (N,) pairs in its row touching at the last pass; worst (N,) largest overlap /
    contact diameter since the host last took it; work (N,) float64 work the impeller did on it [J]
    and angular_impulse (N,) float64 the impeller torque of its contacts (kernels/walls.py) summed
    times dt [N m s], both since the host last took them."""

    def __init__(self, fb: ti.FieldsBuilder, n: int, slots: int, wall_slots: int, cells: int, friction: bool, fp):
        for name in ("x", "v", "omega", "force", "torque", "x_ref"):
            setattr(self, name, _field(fb, fp, (n,), 3))
        self.nbr = _field(fb, ti.i32, (2, n, slots))
        self.nbr_n = _field(fb, ti.i32, (2, n))
        history = (2, n, slots) if friction else (2, 1, 1)
        self.xi = _field(fb, fp, history, 3)
        self.xi_wall = _field(fb, fp, (n, wall_slots) if friction else (1, 1), 3)
        self.touch = _field(fb, ti.i32, (n, -(-slots // 32)))
        self.rev = _field(fb, ti.i32, (n, slots))
        self.rev_n = _field(fb, ti.i32, (n,))
        self.rpos = _field(fb, ti.i32, (n, slots))
        self.rf = _field(fb, fp, (n, slots), 3)
        self.rc = _field(fb, fp, (n, slots), 3)
        self.wall_touch = _field(fb, ti.i32, (n,) if friction else (1,))
        self.particle_cell = _field(fb, ti.i32, (n,))
        self.cell_particles = _field(fb, ti.i32, (n,))
        self.cell_count = _field(fb, ti.i32, (cells,))
        self.cell_fill = _field(fb, ti.i32, (cells,))
        self.cell_start = _field(fb, ti.i32, (cells + 1,))
        self.status = _field(fb, ti.i32, (st.STATUS_SIZE,))
        self.touching = _field(fb, ti.i32, (n,))
        self.old_slot = _field(fb, ti.i32, (n,))
        self.worst = _field(fb, fp, (n,))
        self.work = _field(fb, ti.f64, (n,))
        self.angular_impulse = _field(fb, ti.f64, (n,))
        self.slots = slots


@dataclass
class Control:
    """What a slider moves: impeller speed [rev/min], direction (+1 anticlockwise), angle [rad]."""

    rpm: float = 0.0
    direction: int = 1
    angle: float = 0.0

    @property
    def spin(self) -> float:
        """Signed impeller angular velocity [rad/s]."""
        return self.direction * rpm_to_rad_s(self.rpm)


class _PhaseClock:
    """Adds synchronised wall time per phase into a dict; does nothing without one."""

    def __init__(self, timings: dict | None):
        self.timings = timings
        self.last = time.perf_counter()

    def lap(self, phase: str) -> None:
        if self.timings is None:
            return
        ti.sync()
        now = time.perf_counter()
        self.timings[phase] = self.timings.get(phase, 0.0) + now - self.last
        self.last = now


class Simulator:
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
        self.control = Control(scene.rpm, scene.direction, 0.0)
        self.t = 0.0
        self.steps = 0
        self.labels = scene.labels.copy()
        self._initial_speed = float(np.sqrt((scene.v**2).sum(axis=1)).max())  # [m/s], for the speed guard
        self._ids = np.arange(scene.n)  # slot k holds the particle scene index ids[k]
        self._rebuilds = 0
        self._wall_seconds = 0.0
        self._wall_steps = 0
        self._work_taken = 0.0  # [J] and the overlap maximum the per-particle fields were reset from
        self._overlap_taken = 0.0
        self._means_step = 0  # the step of the last take_impeller_means
        self._old_slots = None  # after a reorder, until the next build: each slot's number in the lists
        self._grid(scene)
        self._allocate(scene.max_neighbours or neighbour_slots(float(scene.radius.min()), float(scene.radius.max()), scene.skin))
        self._load_model(scene)
        self._load_state(scene.x, scene.v, scene.omega)
        self._reorder()
        self._rebuild()
        self._refuse_overlapping_start()

    def _refuse_overlapping_start(self) -> None:
        """A start overlapping beyond the overlap guard (with a particle or a wall) would explode,
        since the springs release the stored energy at once: refuse it. The probing force pass
        leaves no trace (history, work, angular impulse and flags are cleared)."""
        s = self.state
        self._force_pass()
        worst = self._take_max_overlap()
        k = int(s.status[st.PARTICLE])
        for history in (s.xi, s.xi_wall):
            history.fill(0)
        s.work.fill(0)
        s.angular_impulse.fill(0)
        s.status[st.FLAGS] = 0
        s.status[st.PARTICLE] = st.NO_PARTICLE
        if worst > self.scene.overlap_limit:
            partner = self._overlap_partner(k, s.x.to_numpy())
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
        n = self.scene.n
        fb = ti.FieldsBuilder()
        self.model = Model(fb, n, self.fp, self.friction, self.scene.guards, self._wall_kinds(), self.serial)
        self.state = State(fb, n, slots, 3 + self.plates, int(np.prod(self.dims)), self.friction, self.fp)
        self._tree = fb.finalize()

    def _load_model(self, scene: Scene) -> None:
        ids = self._ids
        m, r = scene.mass[ids], scene.radius[ids]
        md = self.model
        md.radius.from_numpy(r.astype(self._np_fp))
        md.mass.from_numpy(m.astype(self._np_fp))
        md.inv_mass.from_numpy((1.0 / m).astype(self._np_fp))
        md.inv_inertia.from_numpy((1.0 / (0.4 * m * r * r)).astype(self._np_fp))
        self._load_constants()

    def _load_state(self, x, v, omega) -> None:
        ids = self._ids
        s = self.state
        s.x.from_numpy(x[ids].astype(self._np_fp))
        s.v.from_numpy(v[ids].astype(self._np_fp))
        s.omega.from_numpy(omega[ids].astype(self._np_fp))
        s.status.fill(0)
        s.status[st.PARTICLE] = st.NO_PARTICLE

    @property
    def _np_fp(self):
        return np.float64 if self.precision == "float64" else np.float32

    # ----- neighbour lists ----------------------------------------------------------------
    @property
    def _cur(self) -> int:
        return self._rebuilds % 2

    def _rebuild(self) -> None:
        """Bin particles and build fresh Verlet lists, carrying contact history over."""
        if self.scene.reorder_every and self._rebuilds and self._rebuilds % self.scene.reorder_every == 0:
            self._reorder()
        self._rebuilds += 1
        md, s = self.model, self.state
        neighbours.bin_particles(md, s)
        s.status[st.NEIGHBOURS_NEEDED] = 0
        renumbered = self._old_slots is not None
        if renumbered:
            s.old_slot.from_numpy(self._old_slots)
        neighbours.build_lists(md, s, self._cur, int(renumbered))
        self._build_reverse()  # on overflow this grows the lists and comes back here
        self._old_slots = None

    def _build_reverse(self) -> None:
        """Where each particle is the partner, from the current lists; grows them on overflow."""
        s = self.state
        neighbours.build_reverse(self.model, s, self._cur)
        status = s.status.to_numpy()
        if status[st.FLAGS] & st.NEIGHBOUR_OVERFLOW:
            s.status[st.FLAGS] = int(status[st.FLAGS]) & ~st.NEIGHBOUR_OVERFLOW
            self._grow(int(status[st.NEIGHBOURS_NEEDED]))

    def _grow(self, needed: int) -> None:
        """Reallocate the neighbour lists with room for `needed` partners, keeping all state."""
        saved = self._state_arrays()
        slots = math.ceil(1.25 * needed)
        self._tree.destroy()
        self._allocate(slots)
        self._load_model(self.scene)
        self._restore(saved)
        self._rebuilds -= 1
        self._rebuild()

    def _reorder(self) -> None:
        """Renumber particles by cell (then by scene index) so neighbours sit close in memory.

        The particle arrays are permuted here; the lists keep the old numbers until the build
        that follows, which finds each pair's spring through old_slot (new slot -> old slot)."""
        s = self.state
        x = s.x.to_numpy().astype(np.float64)
        cell = np.floor((x - self.domain[0]) / self.cell).astype(np.int64)
        cell = np.clip(cell, 0, self.dims - 1)
        key = (cell[:, 2] * self.dims[1] + cell[:, 1]) * self.dims[0] + cell[:, 0]
        perm = np.lexsort((self._ids, key))
        if np.array_equal(perm, np.arange(len(perm))):
            return
        for name in ("x", "v", "omega", "x_ref", "xi_wall", "wall_touch", "worst", "work", "angular_impulse"):
            field = getattr(s, name)
            if field.shape[0] == len(perm):
                field.from_numpy(field.to_numpy()[perm])
        self._ids = self._ids[perm]
        self._load_model(self.scene)
        old = perm if self._old_slots is None else self._old_slots[perm]  # lists still numbered before a pending renumbering
        self._old_slots = old.astype(np.int32)

    def _state_arrays(self) -> dict:
        s = self.state
        arrays = {name: getattr(s, name).to_numpy() for name in ("x", "v", "omega", "x_ref", "nbr", "nbr_n", "xi", "xi_wall",
                                                                 "work", "angular_impulse")}
        arrays["impeller_work"] = np.array(self._work_taken)
        arrays["max_overlap"] = np.array(self._max_overlap())
        return arrays

    def _restore(self, saved: dict) -> None:
        s = self.state
        for name in ("x", "v", "omega", "x_ref", "nbr_n", "xi_wall"):
            getattr(s, name).from_numpy(saved[name])
        self._work_taken = float(saved.get("impeller_work", 0.0))
        self._overlap_taken = float(saved.get("max_overlap", 0.0))
        for name in ("work", "angular_impulse"):  # absent from states saved before the torque was kept
            if name in saved:
                getattr(s, name).from_numpy(saved[name])
            else:
                getattr(s, name).fill(0)
        s.worst.fill(0)
        k = min(saved["nbr"].shape[2], s.slots)
        nbr = np.zeros(s.nbr.shape, np.int32)
        nbr[:, :, :k] = saved["nbr"][:, :, :k]
        s.nbr.from_numpy(nbr)
        xi = np.zeros(s.xi.shape + (3,), self._np_fp)
        xi[:, :, :k] = saved["xi"][:, :, :k]
        s.xi.from_numpy(xi)
        s.touch.fill(-1)  # every slot may hold a spring
        s.wall_touch.fill(-1)

    # ----- stepping -----------------------------------------------------------------------
    def _wall_kinds(self) -> WallKinds:
        sc, imp = self.scene, self.scene.impeller
        return WallKinds(floor=bool(sc.floor), shell=sc.shell is not None, lid=sc.shell is not None and sc.shell.lid,
                         impeller=BLADE if isinstance(imp, Blade) else DISC if isinstance(imp, Disc) else NONE,
                         plates=self.plates, full_plates=isinstance(imp, Blade) and imp.full_plates)

    def _load_constants(self) -> None:
        """The 0-d Model fields: materials, wall geometry, gravity, guards, grid."""
        sc, md = self.scene, self.model
        for field, c in ((md.pp, sc.particle_particle), (md.pw, sc.particle_wall)):
            k_t = c.k_n * c.k_t_ratio
            field[None] = [c.k_n, 2 * c.zeta * math.sqrt(c.k_n), k_t, 2 * c.zeta * c.damping_t_ratio * math.sqrt(k_t), c.friction]
        imp = sc.impeller
        blade = imp if isinstance(imp, Blade) else Blade()
        geometry = np.zeros(WALL_SIZE)
        geometry[[walls.BLADE_LO, walls.BLADE_TIP, walls.BLADE_HALF_THICK, walls.BLADE_Z0, walls.BLADE_Z1]] = [
            -blade.tip_radius if blade.full_plates else 0.0, blade.tip_radius, 0.5 * blade.thickness,
            blade.floor_clearance, blade.floor_clearance + blade.height]
        if sc.shell is not None:
            geometry[walls.SHELL_RADIUS] = sc.shell.radius
            geometry[walls.LID_HEIGHT] = sc.shell.height
        if isinstance(imp, Disc):
            geometry[walls.DISC_RADIUS] = imp.radius
        md.wall[None] = geometry.tolist()
        md.gravity[None] = list(sc.gravity)
        md.skin[None] = sc.skin
        md.overlap_limit[None] = sc.overlap_limit
        md.grid_lo[None] = self.domain[0].tolist()
        md.grid_inv[None] = 1.0 / self.cell
        md.grid_dims.from_numpy(self.dims.astype(np.int32))
        md.domain_lo[None] = self.domain[0].tolist()
        md.domain_hi[None] = self.domain[1].tolist()

    def _impeller_args(self) -> tuple:
        c = self.control
        return self.dt, c.spin, math.cos(c.angle), math.sin(c.angle)

    def _force_pass(self) -> None:
        """Particle-particle and wall forces and torques into state.force / state.torque."""
        kernels_step.step(self.model, self.state, self._cur, *self._impeller_args(), 0.0, False)

    def step(self, n: int = 1, timings: dict | None = None) -> None:
        """Advance n time steps. Raises SimulationError (with a diagnosis) if a guard trips.

        With `timings` (a dict), each phase is launched apart and synchronised, and its wall time
        [s] added under 'forces' (contacts and walls), 'integrate' (with the guard read-back) and
        'neighbours'.
        """
        if runtime.generation() != self._generation:
            raise SimulationError("Taichi was re-initialised with other settings since this Simulator was built: build it again")
        md, s, c = self.model, self.state, self.control
        clock = _PhaseClock(timings)
        speed_limit = self.speed_limit()
        start = time.perf_counter()
        for _ in range(n):
            if timings is None:
                kernels_step.step(md, s, self._cur, *self._impeller_args(), speed_limit, True)
            else:
                self._force_pass()
                clock.lap("forces")
                kernels_step.integrate(md, s, self.dt, speed_limit)
            c.angle += c.spin * self.dt
            self.steps += 1
            self.t = self.steps * self.dt
            flags = s.status[st.FLAGS]
            clock.lap("integrate")
            if flags & st.ERRORS:
                raise SimulationError(self._diagnose(s.status.to_numpy(), speed_limit))
            if flags & st.REBUILD_DUE:
                s.status[st.FLAGS] = flags & ~st.REBUILD_DUE
                self._rebuild()
                clock.lap("neighbours")
        ti.sync()
        self._wall_seconds += time.perf_counter() - start
        self._wall_steps += n

    def forces(self) -> tuple[np.ndarray, np.ndarray]:
        """Force [N] and torque [N m] on each particle (scene order) at the current state, without stepping.

        Note: evaluating forces advances the tangential springs as a step would.
        """
        self._force_pass()
        order = self._scene_order()
        return self.state.force.to_numpy()[order], self.state.torque.to_numpy()[order]

    def neighbour_rows(self, brute_force: bool = False) -> list[np.ndarray]:
        """Each particle's Verlet-list partners (scene indices, sorted; both particles of a pair),
        from the cell list or, for tests, rebuilt by the O(N^2) twin (which drops the contact history)."""
        s = self.state
        if brute_force:
            neighbours.brute_force_lists(self.model, s, self._cur)
            s.xi.fill(0)
            s.touch.fill(-1)
            self._build_reverse()
        nbr, nbr_n = s.nbr.to_numpy()[self._cur], s.nbr_n.to_numpy()[self._cur]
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

    def _overlap_partner(self, k: int, x: np.ndarray) -> str:
        """What slot-k particle overlaps most: a neighbour, the floor, the shell, the lid, else the blade."""
        r = self.scene.radius[self._ids]
        rows, rows_n = self.state.nbr.to_numpy()[self._cur], self.state.nbr_n.to_numpy()[self._cur]
        used = np.arange(rows.shape[1])[None, :] < rows_n[:, None]
        nbr = np.concatenate([rows[k, :rows_n[k]], np.nonzero((used & (rows == k)).any(axis=1))[0]])
        reach = r[k] + r[nbr]
        pair = (reach - np.linalg.norm(x[nbr] - x[k], axis=1)) / reach if len(nbr) else np.zeros(0)
        sc, d = self.scene, 2 * r[k]
        candidates = {"the floor": (r[k] - x[k, 2]) / d if sc.floor else -1.0}
        if sc.shell is not None:
            candidates["the shell"] = (np.hypot(x[k, 0], x[k, 1]) + r[k] - sc.shell.radius) / d
            if sc.shell.lid:
                candidates["the lid"] = (x[k, 2] + r[k] - sc.shell.height) / d
        if len(pair):
            candidates[f"particle {int(self._ids[nbr[np.argmax(pair)]])}"] = float(pair.max())
        name, value = max(candidates.items(), key=lambda kv: kv[1])
        if value < 0.5 * self.scene.overlap_limit and isinstance(sc.impeller, Blade):
            return "the blade"
        return name

    def speed_limit(self) -> float:
        """Speed guard [m/s]: the scene's, else 10 x the largest of the impeller tip speed (at the
        current rpm), the free-fall speed over the domain height and the fastest initial particle."""
        if self.scene.speed_limit is not None:
            return self.scene.speed_limit
        sc = self.scene
        lo, hi = self.domain
        tip = sc.impeller.tip_radius if isinstance(sc.impeller, Blade) else sc.impeller.radius if isinstance(sc.impeller, Disc) else 0.0
        fall = math.sqrt(2.0 * float(np.linalg.norm(sc.gravity)) * float(hi[2] - lo[2]))
        return 10.0 * max(abs(self.control.spin) * tip, fall, self._initial_speed, 0.1)

    def _diagnose(self, status: np.ndarray, speed_limit: float) -> str:
        flags = int(status[st.FLAGS])
        k = int(status[st.PARTICLE])
        x, v = self.state.x.to_numpy(), self.state.v.to_numpy()
        pid = int(self._ids[k]) if 0 <= k < len(self._ids) else -1
        where = (f"particle {pid} at x={np.array2string(x[k], precision=5)} m, v={np.array2string(v[k], precision=4)} m/s"
                 if pid >= 0 else "a particle")
        when = f"t={self.t:.6g} s (step {self.steps})"
        steps_per_contact = self.t_c / self.dt
        if flags & st.NON_FINITE:
            return (f"non-finite state: {where} at {when}; try a smaller numerics.dt_fraction "
                    f"(dt = {self.dt:.3g} s = t_c/{steps_per_contact:.1f})")
        if flags & st.OUTSIDE:
            lo, hi = self.domain
            return (f"escaped particle: {where} left the domain {lo.round(4).tolist()}..{hi.round(4).tolist()} m "
                    f"at {when}; try a smaller dt, a lower rpm or a larger blade clearance")
        if flags & st.OVERLAP:
            worst = self._max_overlap()
            return (f"overlap guard: {where} overlaps {self._overlap_partner(k, x)} by {100 * worst:.1f} % of the contact diameter "
                    f"(limit {100 * self.scene.overlap_limit:.0f} %) at {when}; the contacts are too soft for the "
                    f"load: try a lower rpm, a larger blade clearance or a stiffer k_n with a smaller dt")
        if flags & st.SPEED:
            return (f"speed guard: {where} is faster than {speed_limit:.3g} m/s at {when}; "
                    f"try a smaller dt, a lower rpm or a larger blade clearance")
        return f"status flags {flags} at {when}"

    # ----- control and output -------------------------------------------------------------
    def set_rpm(self, rpm: float) -> None:
        """Set the impeller speed [rev/min] (takes effect at the next step; no recompile)."""
        if not math.isfinite(rpm):
            raise ValueError(f"rpm = {rpm!r}: must be a finite number")
        self.control.rpm = float(rpm)

    def frame(self) -> Frame:
        """A Frame of numpy copies, particles in scene order."""
        s = self.state
        order = self._scene_order()

        def scene_order(field):
            return field.to_numpy()[order]

        return Frame(t=self.t, step=self.steps, x=scene_order(s.x), v=scene_order(s.v),
                     omega=scene_order(s.omega), radius=self.scene.radius.copy(), labels=self.labels.copy(),
                     impeller_angle=self.control.angle, rpm=self.control.rpm)

    def diagnostics(self) -> dict:
        """kinetic_energy [J] (translational + rotational), potential_energy [J] (gravity, zero at
        the origin), impeller_work [J] (done on the particles since the start), max_overlap (largest
        overlap / contact diameter since the previous call),
        contacts (particle pairs touching), dt_over_tc, steps_per_second (wall clock of step())."""
        s = self.state
        m = self.scene.mass[self._ids]
        r = self.scene.radius[self._ids]
        v, w = s.v.to_numpy().astype(np.float64), s.omega.to_numpy().astype(np.float64)
        ke = 0.5 * float(np.sum(m * np.sum(v * v, axis=1))) + 0.5 * float(np.sum(0.4 * m * r * r * np.sum(w * w, axis=1)))
        pe = -float(np.sum(m * (s.x.to_numpy().astype(np.float64) @ np.asarray(self.scene.gravity, float))))
        return {
            "kinetic_energy": ke,
            "potential_energy": pe,
            "impeller_work": self._impeller_work(),
            "max_overlap": self._take_max_overlap(),
            "contacts": int(s.touching.to_numpy().sum()),
            "dt_over_tc": self.dt / self.t_c,
            "steps_per_second": self._wall_steps / self._wall_seconds if self._wall_seconds > 0 else 0.0,
            "neighbour_slots": s.slots,
            "rebuilds": self._rebuilds,
        }

    def take_impeller_means(self) -> tuple[float, float]:
        """Mean impeller torque [N m] and power [W] since the previous call (or the start), then reset.

        The torque is about +z: what the motor supplies to turn the impeller against the particles
        (minus their torque on it), so it is positive when they resist an impeller turning at +rpm,
        and it is there at rest too (the bed's static load). The power is the work the impeller
        does on the particles per second (torque x spin). Both are 0 when no step was taken since."""
        s = self.state
        impulse = float(s.angular_impulse.to_numpy().sum())
        work = float(s.work.to_numpy().sum())
        elapsed = (self.steps - self._means_step) * self.dt
        self._work_taken += work
        s.work.fill(0)
        s.angular_impulse.fill(0)
        self._means_step = self.steps
        return (impulse / elapsed, work / elapsed) if elapsed > 0 else (0.0, 0.0)

    def _max_overlap(self) -> float:
        """Largest overlap / contact diameter since the last _take_max_overlap."""
        return max(self._overlap_taken, float(self.state.worst.to_numpy().max(initial=0.0)))

    def _take_max_overlap(self) -> float:
        worst = self._max_overlap()
        self._overlap_taken = 0.0
        self.state.worst.fill(0)
        return worst

    def _impeller_work(self) -> float:
        """Work done by the impeller on the particles since the start [J] (summed in a fixed order)."""
        return self._work_taken + float(self.state.work.to_numpy().sum())

    def save_state(self) -> tuple[dict, dict]:
        """Everything needed to continue this trajectory bit for bit: (arrays, meta).

        Arrays are in the internal particle order (`ids` maps it to scene order) and include the
        neighbour lists, tangential contact history and the impeller's work and angular impulse not
        yet taken; meta holds time, step, impeller and counters.
        """
        arrays = self._state_arrays()
        arrays.update(ids=self._ids.copy(), labels=self.labels.copy())
        meta = {"t": self.t, "steps": self.steps, "rebuilds": self._rebuilds, "angle": self.control.angle,
                "rpm": self.control.rpm, "direction": self.control.direction,
                "precision": self.precision, "n": self.scene.n, "means_step": self._means_step}
        return arrays, meta

    def load_state(self, arrays: dict, meta: dict) -> None:
        """Continue from `save_state()` output of a Simulator built from the same scene."""
        if int(meta["n"]) != self.scene.n or meta["precision"] != self.precision:
            raise SimulationError(f"state of {meta['n']} particles in {meta['precision']} does not fit this "
                                  f"simulator ({self.scene.n} particles in {self.precision})")
        arrays = _half_lists(arrays)
        need = _slots_needed(arrays, int(meta["rebuilds"]) % 2)
        if need > self.state.slots:
            self._tree.destroy()
            self._allocate(math.ceil(1.25 * need))
        self._ids = np.asarray(arrays["ids"]).copy()
        self.labels = np.asarray(arrays["labels"]).copy()
        self._load_model(self.scene)
        self._restore(arrays)
        self.state.status.fill(0)
        self.state.status[st.PARTICLE] = st.NO_PARTICLE
        self.t, self.steps, self._rebuilds = float(meta["t"]), int(meta["steps"]), int(meta["rebuilds"])
        self.control = Control(float(meta["rpm"]), int(meta["direction"]), float(meta["angle"]))
        self._means_step = int(meta.get("means_step", self.steps))
        self._build_reverse()

    def set_labels(self, labels: np.ndarray) -> None:
        """Recolour: labels (N,) int in scene order."""
        labels = np.asarray(labels, dtype=np.int32)
        if labels.shape != (self.scene.n,):
            raise ValueError(f"labels has shape {labels.shape}, expected ({self.scene.n},)")
        self.labels = labels.copy()

    def close(self) -> None:
        """Free the fields."""
        self._tree.destroy()


def _slots_needed(arrays: dict, cur: int) -> int:
    """Slots per row that hold both saved list buffers and the reverse rows of buffer `cur`."""
    nbr, nbr_n = arrays["nbr"], arrays["nbr_n"]
    used = np.arange(nbr.shape[2])[None, :] < nbr_n[cur][:, None]
    partners = np.bincount(nbr[cur][used], minlength=nbr.shape[1])
    return int(max(nbr_n.max(initial=0), partners.max(initial=0)))


def _half_lists(arrays: dict) -> dict:
    """Arrays whose lists hold each pair once: a list buffer saved full (each pair in both rows)
    keeps the lower index's row and spring; unchanged when they already do."""
    nbr, nbr_n = arrays["nbr"], arrays["nbr_n"]
    used = np.arange(nbr.shape[2])[None, None, :] < nbr_n[:, :, None]
    owner = np.broadcast_to(np.arange(nbr.shape[1])[None, :, None], nbr.shape)
    keep = used & (nbr > owner)
    for b in range(2):
        if not _each_pair_twice(owner[b][used[b]], nbr[b][used[b]]):
            keep[b] = used[b]
    if np.array_equal(keep, used):
        return arrays
    order = np.argsort(~keep, axis=2, kind="stable")  # kept slots first, in their order
    out = dict(arrays, nbr=np.take_along_axis(nbr, order, axis=2).astype(np.int32), nbr_n=keep.sum(axis=2).astype(np.int32))
    if arrays["xi"].shape[1:3] == nbr.shape[1:3]:
        out["xi"] = np.take_along_axis(arrays["xi"], order[..., None], axis=2)
    return out


def _each_pair_twice(owner: np.ndarray, partner: np.ndarray) -> bool:
    """Whether list entries (owner, partner) hold every pair in both rows (a full list)."""
    forward = np.sort(owner.astype(np.int64) << 32 | partner)
    backward = np.sort(partner.astype(np.int64) << 32 | owner)
    return len(forward) > 0 and np.array_equal(forward, backward)
