"""Neighbour search: a cell list built by counting sort, and Verlet lists with tangential history.

From m (Model): grid_lo [m] lowest corner, grid_inv 1/cell size [1/m], grid_dims (3,) cells per
axis, skin [m]; friction (compiled in). Fields of s (State; N particles, C cells, K slots,
double-buffered lists indexed by `cur` in {0, 1}): particle_cell (N,) cell index; cell_count,
cell_fill (C,); cell_start (C+1,); cell_particles (N,); nbr (2, N, K) partner indices, sorted
ascending, each pair once (j > i); nbr_n (2, N) used slots; rev (N, K), rev_n (N,) where each
particle is the partner; xi (2, N, K, 3) tangential spring per slot [m]; touch (N, K/32) touch
bits (contacts.py); x_ref (N, 3) positions at the last rebuild [m].
"""
import taichi as ti

from . import status as st


@ti.func
def cell_of(p, m: ti.template()):
    """Integer cell coordinates of point p, clamped into the grid."""
    c = ti.Vector([0, 0, 0])
    for a in ti.static(range(3)):
        c[a] = ti.min(ti.max(int(ti.floor((p[a] - m.grid_lo[None][a]) * m.grid_inv[None])), 0), m.grid_dims[a] - 1)
    return c


@ti.func
def flat(c, m: ti.template()):
    return (c[2] * m.grid_dims[1] + c[1]) * m.grid_dims[0] + c[0]


@ti.kernel
def bin_particles(m: ti.template(), s: ti.template()):
    """Counting sort of particles into cells: count, exclusive prefix sum, scatter indices, then
    each cell's few indices sorted ascending (the scatter order depends on thread timing)."""
    ti.loop_config(serialize=m.serial)
    for c in range(s.cell_count.shape[0]):
        s.cell_count[c] = 0
        s.cell_fill[c] = 0
    ti.loop_config(serialize=m.serial)
    for i in range(s.x.shape[0]):
        c = flat(cell_of(s.x[i], m), m)
        s.particle_cell[i] = c
        ti.atomic_add(s.cell_count[c], 1)
    ti.loop_config(serialize=True)
    for c in range(s.cell_count.shape[0]):
        s.cell_start[c + 1] = s.cell_start[c] + s.cell_count[c]
    ti.loop_config(serialize=m.serial)
    for i in range(s.x.shape[0]):
        c = s.particle_cell[i]
        s.cell_particles[s.cell_start[c] + ti.atomic_add(s.cell_fill[c], 1)] = i
    ti.loop_config(serialize=m.serial)
    for c in range(s.cell_count.shape[0]):
        for a in range(s.cell_start[c] + 1, s.cell_start[c + 1]):
            j = s.cell_particles[a]
            b = a - 1
            while b >= s.cell_start[c] and s.cell_particles[b] > j:
                s.cell_particles[b + 1] = s.cell_particles[b]
                b -= 1
            s.cell_particles[b + 1] = j


@ti.kernel
def build_lists(m: ti.template(), s: ti.template(), cur: int):
    """Verlet list of every particle into buffer `cur`: partners j > i with |x_i - x_j| < r_i + r_j + skin
(each pair in one row: half lists).

    Rows are sorted by partner index (so force sums run in a fixed order whatever the thread
    count). Cells are visited in increasing flat index and hold sorted indices, so with particles
    numbered by cell (Simulator._reorder) a row arrives nearly sorted and its insertion sort is
    cheap. Each slot's tangential spring is carried over from the previous list (buffer
    1 - cur) when the same partner was there, else zeroed. Overflow sets NEIGHBOUR_OVERFLOW and
    reports the count needed.
    """
    K = ti.static(s.nbr.shape[2])
    old = 1 - cur
    skin = m.skin[None]
    ti.loop_config(serialize=m.serial)
    for i in range(s.x.shape[0]):
        p = s.x[i]
        ci = cell_of(p, m)
        count = 0
        for dz, dy, dx in ti.static(ti.ndrange((-1, 2), (-1, 2), (-1, 2))):
            cc = ci + ti.Vector([dx, dy, dz])
            if 0 <= cc[0] < m.grid_dims[0] and 0 <= cc[1] < m.grid_dims[1] and 0 <= cc[2] < m.grid_dims[2]:
                c = flat(cc, m)
                for k in range(s.cell_start[c], s.cell_start[c + 1]):
                    j = s.cell_particles[k]
                    cut = m.radius[i] + m.radius[j] + skin
                    if j > i and (p - s.x[j]).norm_sqr() < cut * cut:
                        if count < K:
                            s.nbr[cur, i, count] = j
                        count += 1
        if count > K:
            ti.atomic_or(s.status[st.FLAGS], st.NEIGHBOUR_OVERFLOW)
            ti.atomic_min(s.status[st.PARTICLE], i)
        if count > s.status[st.NEIGHBOURS_NEEDED]:
            ti.atomic_max(s.status[st.NEIGHBOURS_NEEDED], count)
        n = ti.min(count, K)
        for a in range(1, n):  # insertion sort of the row
            j = s.nbr[cur, i, a]
            b = a - 1
            while b >= 0 and s.nbr[cur, i, b] > j:
                s.nbr[cur, i, b + 1] = s.nbr[cur, i, b]
                b -= 1
            s.nbr[cur, i, b + 1] = j
        s.nbr_n[cur, i] = n
        if ti.static(m.friction):
            o = 0
            n_old = s.nbr_n[old, i]
            for a in range(n):
                j = s.nbr[cur, i, a]
                while o < n_old and s.nbr[old, i, o] < j:
                    o += 1
                h = ti.Vector([0.0, 0.0, 0.0])
                if o < n_old and s.nbr[old, i, o] == j:
                    h = s.xi[old, i, o]
                s.xi[cur, i, a] = h
        for w in range(s.touch.shape[1]):
            s.touch[i, w] = -1  # any slot may hold a spring or a force: the next pass sorts them out
        s.x_ref[i] = p


@ti.kernel
def brute_force_lists(m: ti.template(), s: ti.template(), cur: int):
    """O(N^2) twin of build_lists (for tests): same cutoff, same sorted rows, no history; then
    build_reverse."""
    K = ti.static(s.nbr.shape[2])
    ti.loop_config(serialize=m.serial)
    for i in range(s.x.shape[0]):
        count = 0
        for j in range(i + 1, s.x.shape[0]):
            cut = m.radius[i] + m.radius[j] + m.skin[None]
            if j > i and (s.x[i] - s.x[j]).norm_sqr() < cut * cut:
                if count < K:
                    s.nbr[cur, i, count] = j
                count += 1
        if count > K:
            ti.atomic_or(s.status[st.FLAGS], st.NEIGHBOUR_OVERFLOW)
        s.nbr_n[cur, i] = ti.min(count, K)


@ti.kernel
def build_reverse(m: ti.template(), s: ti.template(), cur: int):
    """For each particle the slots k * K + b of the rows it is the partner in (s.rev, s.rev_n),
    sorted (the scatter order depends on thread timing), and for each slot (k, b) its place in
    its partner's reverse row, s.rpos[k, b]. More than K sets NEIGHBOUR_OVERFLOW and reports the
    count needed."""
    K = ti.static(s.nbr.shape[2])
    ti.loop_config(serialize=m.serial)
    for i in range(s.rev_n.shape[0]):
        s.rev_n[i] = 0
    ti.loop_config(serialize=m.serial)
    for k in range(s.x.shape[0]):
        for b in range(s.nbr_n[cur, k]):
            j = s.nbr[cur, k, b]
            e = ti.atomic_add(s.rev_n[j], 1)
            if e < K:
                s.rev[j, e] = k * K + b
    ti.loop_config(serialize=m.serial)
    for i in range(s.rev_n.shape[0]):
        count = s.rev_n[i]
        if count > K:
            ti.atomic_or(s.status[st.FLAGS], st.NEIGHBOUR_OVERFLOW)
            ti.atomic_min(s.status[st.PARTICLE], i)
            ti.atomic_max(s.status[st.NEIGHBOURS_NEEDED], count)
        n = ti.min(count, K)
        s.rev_n[i] = n
        for a in range(1, n):
            e = s.rev[i, a]
            b = a - 1
            while b >= 0 and s.rev[i, b] > e:
                s.rev[i, b + 1] = s.rev[i, b]
                b -= 1
            s.rev[i, b + 1] = e
    ti.loop_config(serialize=m.serial)
    for i in range(s.rev_n.shape[0]):
        for e in range(s.rev_n[i]):
            k = s.rev[i, e] // K
            s.rpos[k, s.rev[i, e] - k * K] = e
