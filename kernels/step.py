"""The DEM step as one kernel of two passes over the particles: every pair once (contacts.py),
then each particle's reverse pairs, walls and move. One launch per step keeps the host's share
small; a serial scene (few particles, one thread) runs many steps a launch (`serial_steps`), and
rebuilds its neighbour lists inside it too, so it compiles one kernel for both. Either
kernel with `move` = 0 is a force evaluation (a runtime argument, so that a scene compiles one step
kernel, not a moving and a probing one), `integrate` the move alone. The per-phase
profile (Simulator.step with timings) launches the force pass as `profile_pairs`, `profile_walls`
and `profile_gather`, the same arithmetic in three kernels, so that each is timed apart.

m (Model) holds what is fixed at build: radii, masses, materials m.pp and m.pw (k_n [N/m], b_n,
k_t [N/m], b_t, mu), walls, guards; s (State) holds what changes. Arguments: cur (the list
buffer in use), dt [s], spin [rad/s] and the impeller angle as its cosine and sine, speed_limit [m/s].
"""
import taichi as ti

from . import status as st
from .contacts import pair_sum, reverse_sum
from .integrate import advance
from .neighbours import build_in_order, reverse_in_order
from .walls import NONE, wall_sum


@ti.func
def _pairs_of(i, m: ti.template(), s: ti.template(), cur, dt):
    """First pass: the pairs of particle i's row; their force into s.force[i] and their n x f into
    s.torque[i] (finished by _finish_forces); the running maximum, the overlap guard, the contact count."""
    f, c, worst, touching = pair_sum(i, m, s, cur, dt)
    s.force[i] = f
    s.torque[i] = c
    _record(i, m, s, worst)
    s.touching[i] = touching


@ti.func
def _finish_forces(i, m: ti.template(), s: ti.template(), dt, spin, cos_a, sin_a):
    """Second pass: the walls, then the pairs where particle i is the partner; torque from n x f."""
    f_w, t_w = _walls_of(i, m, s, dt, spin, cos_a, sin_a)
    _gather(i, m, s, f_w, t_w)


@ti.func
def _walls_of(i, m: ti.template(), s: ti.template(), dt, spin, cos_a, sin_a):
    """(force [N], torque [N m]) of the walls on particle i; its overlap record, and the impeller's
    work on i and its torque times dt (float64, diagnostics) into s.work, s.angular_impulse."""
    f_w, t_w, worst, power, moment = wall_sum(i, m, s, dt, spin, cos_a, sin_a)
    _record(i, m, s, worst)
    if ti.static(m.walls.impeller != NONE):
        if power != 0.0:
            s.work[i] += ti.cast(power * dt, ti.f64)
        if moment != 0.0:
            s.angular_impulse[i] += ti.cast(moment * dt, ti.f64)
    return f_w, t_w


@ti.func
def _gather(i, m: ti.template(), s: ti.template(), f_w, t_w):
    """Add the pairs where particle i is the partner and the walls' f_w [N], t_w [N m] to the first pass's sums."""
    f, c = reverse_sum(i, s)
    s.force[i] += f + f_w
    s.torque[i] = t_w - m.radius[i] * (s.torque[i] + c)


@ti.func
def _record(i, m: ti.template(), s: ti.template(), worst):
    """The running maximum overlap and, with m.guards, the overlap guard."""
    s.worst[i] = ti.max(s.worst[i], worst)
    if ti.static(m.guards):
        if worst > m.overlap_limit[None]:
            ti.atomic_or(s.status[st.FLAGS], st.OVERLAP)
            ti.atomic_min(s.status[st.PARTICLE], i)


@ti.kernel
def step(m: ti.template(), s: ti.template(), cur: int, dt: float, spin: float, cos_a: float, sin_a: float,
         speed_limit: float, move: int):
    """One time step: forces at the current state, then (with `move` != 0) the move. Without it, only
    the forces and torques (the tangential springs advance as in a step)."""
    ti.loop_config(serialize=m.serial)
    for i in range(m.count[None]):
        _pairs_of(i, m, s, cur, dt)
    ti.loop_config(serialize=m.serial)
    for i in range(m.count[None]):
        _finish_forces(i, m, s, dt, spin, cos_a, sin_a)
        if move != 0:
            advance(i, m, s, dt, speed_limit)


# what a serial scene's launch does before its steps (serial_steps' `first`)
STEPS_ONLY, REBUILD_FIRST, REVERSE_FIRST = 0, 1, 2


@ti.kernel
def serial_steps(m: ti.template(), s: ti.template(), cur: int, trig: ti.types.ndarray(ndim=2), steps: int, dt: float,
                 spin: float, speed_limit: float, move: int, rebuilds: int, reorder_every: int, first: int,
                 renumbered: int) -> ti.types.vector(2, ti.i32):
    """A serial scene's (m.serial) launch: with `first` = REBUILD_FIRST the neighbour build of
    Simulator.rebuild_lists into buffer cur (`renumbered` as build_lists'), with REVERSE_FIRST
    build_reverse alone; then up to `steps` steps, trig[k] the (cosine, sine) of the impeller angle
    at the k-th. A step that sets REBUILD_DUE alone is followed by the rebuild, in place into the
    other buffer, unless it is one the host re-sorts the particles at (the rebuild after every
    reorder_every-th of them; `rebuilds` were done before this launch). It stops after a step that
    leaves a flag set (an error, or a rebuild for the host) or after a rebuild that overflows the
    lists. Returns (steps done, rebuilds done). Every loop is the parallel kernels' arithmetic, loop
    for loop (step, bin_particles, build_lists, build_reverse), `move` included."""
    done = 0
    built = 0
    buf = cur
    ti.loop_config(serialize=True)
    for _ in range(1):
        build = int(first == REBUILD_FIRST)  # one copy of each build loop in the kernel: it compiles faster
        reverse = int(first != STEPS_ONLY)
        fresh = renumbered
        while True:
            if build:
                build_in_order(m, s, buf, fresh)
            if reverse:
                reverse_in_order(m, s, buf)
            if (build or reverse) and s.status[st.FLAGS] != 0:
                break
            build, reverse, fresh = 0, 0, 0
            if done == steps:
                break
            for i in range(m.count[None]):
                _pairs_of(i, m, s, buf, dt)
            for i in range(m.count[None]):
                _finish_forces(i, m, s, dt, spin, trig[done, 0], trig[done, 1])
                if move != 0:
                    advance(i, m, s, dt, speed_limit)
            done += 1
            if s.status[st.FLAGS] == st.REBUILD_DUE:
                r = rebuilds + built
                if reorder_every == 0 or r == 0 or r % reorder_every != 0:  # not Simulator._reorder's turn
                    s.status[st.FLAGS] = 0
                    built += 1
                    buf = 1 - buf
                    build, reverse = 1, 1
            if s.status[st.FLAGS] != 0:
                break
    return ti.Vector([done, built])


@ti.kernel
def integrate(m: ti.template(), s: ti.template(), dt: float, speed_limit: float):
    """The move of a step, after `forces`."""
    ti.loop_config(serialize=m.serial)
    for i in range(m.count[None]):
        advance(i, m, s, dt, speed_limit)


@ti.kernel
def profile_pairs(m: ti.template(), s: ti.template(), cur: int, dt: float):
    """The first pass alone (the per-phase profile)."""
    ti.loop_config(serialize=m.serial)
    for i in range(m.count[None]):
        _pairs_of(i, m, s, cur, dt)


@ti.kernel
def profile_walls(m: ti.template(), s: ti.template(), dt: float, spin: float, cos_a: float, sin_a: float, w: ti.template()):
    """The second pass's walls alone, their force and torque into w.force, w.torque (the per-phase profile)."""
    ti.loop_config(serialize=m.serial)
    for i in range(m.count[None]):
        w.force[i], w.torque[i] = _walls_of(i, m, s, dt, spin, cos_a, sin_a)


@ti.kernel
def profile_gather(m: ti.template(), s: ti.template(), w: ti.template()):
    """The rest of the second pass after `profile_walls`: the reverse pairs, and the sums (the per-phase profile)."""
    ti.loop_config(serialize=m.serial)
    for i in range(m.count[None]):
        _gather(i, m, s, w.force[i], w.torque[i])
