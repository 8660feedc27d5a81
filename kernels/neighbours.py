"""Neighbour search: a cell list built by counting sort, and Verlet lists with tangential history.

Fields (N particles, C cells, K slots, double-buffered lists indexed by `cur` in {0, 1}):
  grid_lo (3,) [m] lowest corner; grid_inv (0-d) 1/cell size [1/m]; grid_dims (3,) cells per axis;
  particle_cell (N,) cell index; cell_count, cell_fill (C,); cell_start (C+1,); cell_particles (N,);
  nbr (2, N, K) partner indices, sorted ascending; nbr_n (2, N) used slots;
  xi (2, N, K, 3) tangential spring per slot [m]; x_ref (N, 3) positions at the last rebuild [m].
"""
import taichi as ti

from . import status as st


@ti.func
def cell_of(p, grid_lo, grid_inv, grid_dims):
    """Integer cell coordinates of point p, clamped into the grid."""
    c = ti.Vector([0, 0, 0])
    for a in ti.static(range(3)):
        c[a] = ti.min(ti.max(int(ti.floor((p[a] - grid_lo[a]) * grid_inv[None])), 0), grid_dims[a] - 1)
    return c


@ti.func
def flat(c, grid_dims):
    return (c[2] * grid_dims[1] + c[1]) * grid_dims[0] + c[0]


@ti.kernel
def bin_particles(x: ti.template(), grid_lo: ti.template(), grid_inv: ti.template(), grid_dims: ti.template(),
                  particle_cell: ti.template(), cell_count: ti.template(), cell_start: ti.template(),
                  cell_fill: ti.template(), cell_particles: ti.template()):
    """Counting sort of particles into cells: count, exclusive prefix sum, scatter indices, then
    each cell's few indices sorted ascending (the scatter order depends on thread timing)."""
    for c in cell_count:
        cell_count[c] = 0
        cell_fill[c] = 0
    for i in x:
        c = flat(cell_of(x[i], grid_lo, grid_inv, grid_dims), grid_dims)
        particle_cell[i] = c
        ti.atomic_add(cell_count[c], 1)
    ti.loop_config(serialize=True)
    for c in range(cell_count.shape[0]):
        cell_start[c + 1] = cell_start[c] + cell_count[c]
    for i in x:
        c = particle_cell[i]
        cell_particles[cell_start[c] + ti.atomic_add(cell_fill[c], 1)] = i
    for c in cell_count:
        for a in range(cell_start[c] + 1, cell_start[c + 1]):
            j = cell_particles[a]
            b = a - 1
            while b >= cell_start[c] and cell_particles[b] > j:
                cell_particles[b + 1] = cell_particles[b]
                b -= 1
            cell_particles[b + 1] = j


@ti.kernel
def build_lists(x: ti.template(), radius: ti.template(), grid_lo: ti.template(), grid_inv: ti.template(),
                grid_dims: ti.template(), cell_start: ti.template(), cell_particles: ti.template(),
                nbr: ti.template(), nbr_n: ti.template(), xi: ti.template(), x_ref: ti.template(),
                status: ti.template(), cur: int, skin: float, friction: ti.template()):
    """Verlet list of every particle into buffer `cur`: partners j with |x_i - x_j| < r_i + r_j + skin.

    Rows are sorted by partner index (so force sums run in a fixed order whatever the thread
    count). Cells are visited in increasing flat index and hold sorted indices, so with particles
    numbered by cell (Simulator._reorder) a row arrives nearly sorted and its insertion sort is
    cheap. Each slot's tangential spring is carried over from the previous list (buffer
    1 - cur) when the same partner was there, else zeroed. Overflow sets NEIGHBOUR_OVERFLOW and
    reports the count needed.
    """
    K = ti.static(nbr.shape[2])
    old = 1 - cur
    for i in x:
        p = x[i]
        ci = cell_of(p, grid_lo, grid_inv, grid_dims)
        count = 0
        for dz, dy, dx in ti.static(ti.ndrange((-1, 2), (-1, 2), (-1, 2))):
            cc = ci + ti.Vector([dx, dy, dz])
            if 0 <= cc[0] < grid_dims[0] and 0 <= cc[1] < grid_dims[1] and 0 <= cc[2] < grid_dims[2]:
                c = flat(cc, grid_dims)
                for k in range(cell_start[c], cell_start[c + 1]):
                    j = cell_particles[k]
                    cut = radius[i] + radius[j] + skin
                    if j != i and (p - x[j]).norm_sqr() < cut * cut:
                        if count < K:
                            nbr[cur, i, count] = j
                        count += 1
        if count > K:
            ti.atomic_or(status[st.FLAGS], st.NEIGHBOUR_OVERFLOW)
            ti.atomic_min(status[st.PARTICLE], i)
        ti.atomic_max(status[st.NEIGHBOURS_NEEDED], count)
        n = ti.min(count, K)
        for a in range(1, n):  # insertion sort of the row
            j = nbr[cur, i, a]
            b = a - 1
            while b >= 0 and nbr[cur, i, b] > j:
                nbr[cur, i, b + 1] = nbr[cur, i, b]
                b -= 1
            nbr[cur, i, b + 1] = j
        nbr_n[cur, i] = n
        if ti.static(friction):
            o = 0
            n_old = nbr_n[old, i]
            for a in range(n):
                j = nbr[cur, i, a]
                while o < n_old and nbr[old, i, o] < j:
                    o += 1
                h = ti.Vector([0.0, 0.0, 0.0])
                if o < n_old and nbr[old, i, o] == j:
                    h = xi[old, i, o]
                xi[cur, i, a] = h
        x_ref[i] = p


@ti.kernel
def brute_force_lists(x: ti.template(), radius: ti.template(), nbr: ti.template(), nbr_n: ti.template(),
                      status: ti.template(), cur: int, skin: float):
    """O(N^2) twin of build_lists (for tests): same cutoff, same sorted rows, no history."""
    K = ti.static(nbr.shape[2])
    for i in x:
        count = 0
        for j in range(x.shape[0]):
            cut = radius[i] + radius[j] + skin
            if j != i and (x[i] - x[j]).norm_sqr() < cut * cut:
                if count < K:
                    nbr[cur, i, count] = j
                count += 1
        if count > K:
            ti.atomic_or(status[st.FLAGS], st.NEIGHBOUR_OVERFLOW)
        nbr_n[cur, i] = ti.min(count, K)
