"""Particle <-> grid transfers (thesis 4.1.1, 4.1.2, 4.1.4).

Kernel splat of a per-particle scalar q [n] onto the cell centres x_c (thesis eq. of 4.1.1):

    out[c] = sum_j q_j W(|x_c - x_j|, h)

The density grid is the splat of q_j = m0 [mass]; a pressure grid is the splat of
q_j = p_j V0 with V0 = dx^2, so that it approximates the pressure field (for h = dx a unit
field on a lattice of one particle per cell gives 1.0009 with the particles at the cell
centres, between 0.997 and 1.004 for other offsets). Two equivalent methods
(Figure 4.2): distribution (`splat_scatter`, loop over particles, one private grid per
thread, then a reduction) and gathering (`splat_gather`, loop over cells, reading particles
from a cell list built by `build_cell_list`; no races). They agree to round-off.
Distribution also comes split in two, `splat_weights` (the kernel values of each particle's
window, evaluated once) and `splat_weighted` (a splat from them), so that the density and
pressure grids of one step share one kernel evaluation.

Bilinear interpolation uses nodes at the cell centres; positions beyond the outermost
centres are clamped onto them, so the four weights always sum to one. `grid_to_particles`
samples a grid at particles; `particles_to_grid` is its reverse (area weights, Figure 4.5),
adding each particle's value times the weight of each of its four cells. Both accept
scalars (grid (nx, ny), particles [n]) or vectors (grid (nx, ny, k), particles [n, k]).
Grids need nx, ny >= 2. The grids and per-particle values of the bilinear transfers and
every output array must be C-contiguous (e.g. np.ascontiguousarray(rotate_grid(g, k))).

Scratch for the distribution methods: float64 [nchunks, >= nx * ny * k]; the particles are
split into nchunks chunks, one per thread (nchunks = numba.get_num_threads() is best).
"""

from __future__ import annotations

import math

from numba import njit, prange

from nnsph.sph.kernel import SUPPORT, W, W_branchless


@njit(inline="always", fastmath=True, cache=True)
def _cell_of(x0, x1, dx, nx, ny):
    """Flat index i * ny + j of the cell holding (x0, x1), clamped into the grid."""
    i = min(max(int(math.floor(x0 / dx)), 0), nx - 1)
    j = min(max(int(math.floor(x1 / dx)), 0), ny - 1)
    return i * ny + j


@njit(inline="always", fastmath=True, cache=True)
def _bilinear(x0, x1, dx, nx, ny):
    """Lower-left node (i0, j0) and fractions (fx, fy) in [0, 1] of a point among cell centres."""
    u = min(max(x0 / dx - 0.5, 0.0), nx - 1.0)  # clamp at the outermost centres
    v = min(max(x1 / dx - 0.5, 0.0), ny - 1.0)
    i0 = max(min(int(u), nx - 2), 0)  # the outer max keeps NaN positions inside the arrays
    j0 = max(min(int(v), ny - 2), 0)
    return i0, j0, u - i0, v - j0


@njit(inline="always", cache=True)
def _spread_step(n):
    """Step a ~ 0.618 n coprime to n: r -> (r a) mod n visits every row once, and rows of
    consecutive r lie far apart (balances threads when the fluid fills only part of the grid)."""
    a = max(int(0.618 * n), 1)
    while math.gcd(a, n) != 1:
        a += 1
    return a


@njit(parallel=True, fastmath=True, cache=True)
def sum_private(scratch, out_flat):
    """out_flat[c] = sum_t scratch[t, c]: reduction of the per-thread private grids."""
    for c in prange(out_flat.shape[0]):
        acc = 0.0
        for t in range(scratch.shape[0]):
            acc += scratch[t, c]
        out_flat[c] = acc


@njit(fastmath=True, cache=True)
def build_cell_list(x, dx, nx, ny, cell_start, order):
    """Counting sort of particles into cells: the particles of flat cell c are
    order[cell_start[c]:cell_start[c + 1]].

    x [n, 2] positions; cell_start int64 [nx * ny + 1]; order int64 [n]. Particles outside the
    grid go to the nearest edge cell (gathering stays exact: the distance test decides).
    """
    n = x.shape[0]
    m = nx * ny
    cell_start[:] = 0
    for p in range(n):
        cell_start[_cell_of(x[p, 0], x[p, 1], dx, nx, ny) + 1] += 1
    for c in range(m):
        cell_start[c + 1] += cell_start[c]
    for p in range(n):
        c = _cell_of(x[p, 0], x[p, 1], dx, nx, ny)
        order[cell_start[c]] = p
        cell_start[c] += 1  # ends as the start of cell c + 1 ...
    for c in range(m, 0, -1):  # ... so shift back by one cell
        cell_start[c] = cell_start[c - 1]
    cell_start[0] = 0


@njit(parallel=True, fastmath=True, cache=True)
def splat_scatter(x, q, dx, h, out, scratch):
    """Distribution (Figure 4.2, method 1): out (nx, ny) = sum_j q_j W(|x_c - x_j|, h).

    x [n, 2], q [n]; dx cell size, h smoothing length [length]; scratch [nchunks, >= nx*ny].
    """
    nx, ny = out.shape
    m = nx * ny
    n = x.shape[0]
    nchunks = scratch.shape[0]
    s = SUPPORT * h / dx  # support radius in cells
    r2max = (SUPPORT * h) ** 2
    for t in prange(nchunks):
        buf = scratch[t]
        for c in range(m):
            buf[c] = 0.0
        for p in range(t * n // nchunks, (t + 1) * n // nchunks):
            u = x[p, 0] / dx - 0.5  # position in cell-centre coordinates
            v = x[p, 1] / dx - 0.5
            i0 = max(int(math.floor(u - s)) + 1, 0)
            i1 = min(int(math.floor(u + s)), nx - 1)
            j0 = max(int(math.floor(v - s)) + 1, 0)
            j1 = min(int(math.floor(v + s)), ny - 1)
            for i in range(i0, i1 + 1):
                rx = (i + 0.5) * dx - x[p, 0]
                for j in range(j0, j1 + 1):
                    ry = (j + 0.5) * dx - x[p, 1]
                    r2 = rx * rx + ry * ry
                    if r2 < r2max:
                        buf[i * ny + j] += q[p] * W(math.sqrt(r2), h)
    sum_private(scratch, out.reshape(m))


def window_size(h: float, dx: float) -> int:
    """Cells per axis of a particle's splat window: the cell centres strictly within
    SUPPORT * h of a point span at most ceil(2 SUPPORT h / dx) cells (4 for h = dx)."""
    return int(math.ceil(2.0 * SUPPORT * h / dx - 1e-12))


@njit(parallel=True, fastmath=True, cache=True)
def splat_weights(x, dx, h, nx, ny, corner, wts):
    """Kernel weights of every particle on its K x K window of cell centres (the distribution
    splat, Figure 4.2, split in two so that several splats at the same positions share one
    kernel evaluation).

    x [n, 2]; corner int64 [n, 2] (out): the window's lower-left cell (i0, j0), possibly outside
    the grid; wts [n, K * K] (out): W(|x_c - x_p|, h) of cell (i0 + a, j0 + b) at a * K + b,
    0 for cells outside the grid or the support. K = `window_size(h, dx)`.
    The window is evaluated whole, without a test per cell, and the cells outside the grid
    are zeroed after, only for the windows that stick out (1.4x faster than testing each).
    """
    n = x.shape[0]
    kk = wts.shape[1]
    k = int(math.sqrt(kk) + 0.5)
    s = SUPPORT * h / dx
    for p in prange(n):
        xp = x[p, 0]
        yp = x[p, 1]
        i0 = int(math.floor(xp / dx - 0.5 - s)) + 1
        j0 = int(math.floor(yp / dx - 0.5 - s)) + 1
        corner[p, 0] = i0
        corner[p, 1] = j0
        if k == 4:  # h = dx: constant trip counts, which the compiler unrolls and vectorises (2x faster)
            for a in range(4):
                rx = (i0 + a + 0.5) * dx - xp
                rx2 = rx * rx
                for b in range(4):
                    ry = (j0 + b + 0.5) * dx - yp
                    wts[p, a * 4 + b] = W_branchless(math.sqrt(rx2 + ry * ry), h)
        else:
            for a in range(k):
                rx = (i0 + a + 0.5) * dx - xp
                rx2 = rx * rx
                for b in range(k):
                    ry = (j0 + b + 0.5) * dx - yp
                    wts[p, a * k + b] = W_branchless(math.sqrt(rx2 + ry * ry), h)
        if i0 < 0 or i0 + k > nx or j0 < 0 or j0 + k > ny:
            for a in range(k):
                for b in range(k):
                    if not (0 <= i0 + a < nx and 0 <= j0 + b < ny):
                        wts[p, a * k + b] = 0.0


@njit(parallel=True, fastmath=True, cache=True)
def splat_weighted(corner, wts, q, out, scratch):
    """out (nx, ny) = sum_j q_j W(|x_c - x_j|, h) from the weights of `splat_weights`
    (private grid per thread, then `sum_private`); q [n]; scratch [nchunks, >= nx*ny]."""
    nx, ny = out.shape
    m = nx * ny
    n = q.shape[0]
    kk = wts.shape[1]
    k = int(math.sqrt(kk) + 0.5)
    nchunks = scratch.shape[0]
    out_flat = out.reshape(m)
    for t in prange(nchunks):
        buf = scratch[t] if nchunks > 1 else out_flat  # one thread: no private grid needed
        for c in range(m):
            buf[c] = 0.0
        for p in range(t * n // nchunks, (t + 1) * n // nchunks):
            qp = q[p]
            if qp != 0.0:  # e.g. a particle at zero pseudo pressure adds nothing
                _add_window(buf, nx, ny, corner[p, 0], corner[p, 1], k, wts, p, qp)
    if nchunks > 1:
        sum_private(scratch, out_flat)


@njit(inline="always", fastmath=True, cache=True)
def _add_window(buf, nx, ny, i0, j0, k, wts, p, q):
    """buf[(i0 + a) * ny + j0 + b] += q * wts[p, a * k + b] over the window cells inside the grid
    (wts indexed in place: a row view per particle costs more than the adds here)."""
    if k == 4 and i0 >= 0 and i0 + 4 <= nx and j0 >= 0 and j0 + 4 <= ny:  # h = dx, inside: unrolled
        for a in range(4):
            row = (i0 + a) * ny + j0
            for b in range(4):
                buf[row + b] += q * wts[p, a * 4 + b]
    elif i0 >= 0 and i0 + k <= nx and j0 >= 0 and j0 + k <= ny:  # the usual case: no tests per cell
        for a in range(k):
            row = (i0 + a) * ny + j0
            for b in range(k):
                buf[row + b] += q * wts[p, a * k + b]
    else:
        for a in range(k):
            i = i0 + a
            if 0 <= i < nx:
                for b in range(k):
                    j = j0 + b
                    if 0 <= j < ny:
                        buf[i * ny + j] += q * wts[p, a * k + b]


@njit(parallel=True, fastmath=True, cache=True)
def splat_gather(x, q, dx, h, cell_start, order, out):
    """Gathering (Figure 4.2, method 2): out (nx, ny) = sum_j q_j W(|x_c - x_j|, h).

    Same result as `splat_scatter`; cell_start, order from `build_cell_list(x, dx, nx, ny, ...)`.
    """
    nx, ny = out.shape
    s = SUPPORT * h / dx
    r2max = (SUPPORT * h) ** 2
    step = _spread_step(nx)
    for r in prange(nx):
        i = (r * step) % nx  # each thread's block of r spreads over the whole grid
        cx = (i + 0.5) * dx
        k0 = max(int(math.floor(i + 0.5 - s)), 0)  # rows of cells that can hold particles within 2h
        k1 = min(int(math.floor(i + 0.5 + s)), nx - 1)
        for j in range(ny):
            cy = (j + 0.5) * dx
            l0 = max(int(math.floor(j + 0.5 - s)), 0)
            l1 = min(int(math.floor(j + 0.5 + s)), ny - 1)
            acc = 0.0
            for k in range(k0, k1 + 1):  # cells (k, l0..l1) are contiguous in the cell list
                for a in range(cell_start[k * ny + l0], cell_start[k * ny + l1 + 1]):
                    p = order[a]
                    rx = cx - x[p, 0]
                    ry = cy - x[p, 1]
                    r2 = rx * rx + ry * ry
                    if r2 < r2max:
                        acc += q[p] * W(math.sqrt(r2), h)
            out[i, j] = acc


@njit(parallel=True, fastmath=True, cache=True)
def grid_to_particles(g, dx, x, out):
    """Bilinear interpolation (thesis 4.1.2) of g (nx, ny) or (nx, ny, k) at x [n, 2] into
    out [n] or [n, k]; nodes at cell centres, clamped at the outermost ones."""
    nx, ny = g.shape[0], g.shape[1]
    n = x.shape[0]
    g3 = g.reshape((nx, ny, -1))
    o2 = out.reshape((n, -1))
    for p in prange(n):
        i0, j0, fx, fy = _bilinear(x[p, 0], x[p, 1], dx, nx, ny)
        for k in range(g3.shape[2]):
            o2[p, k] = (1.0 - fx) * ((1.0 - fy) * g3[i0, j0, k] + fy * g3[i0, j0 + 1, k]) + fx * (
                (1.0 - fy) * g3[i0 + 1, j0, k] + fy * g3[i0 + 1, j0 + 1, k]
            )


@njit(parallel=True, fastmath=True, cache=True)
def particles_to_grid(x, f, dx, out, scratch):
    """Reverse bilinear interpolation (thesis 4.1.4, Figure 4.5): out (nx, ny[, k]) =
    sum_j w_c(x_j) f_j, with w_c the area weight of cell centre c; f [n] or [n, k].

    The weights of each particle sum to one, so sum(out) == sum(f). scratch [nchunks, >= nx*ny*k].
    """
    nx, ny = out.shape[0], out.shape[1]
    n = x.shape[0]
    f2 = f.reshape((n, -1))
    nk = f2.shape[1]
    m = nx * ny * nk
    nchunks = scratch.shape[0]
    for t in prange(nchunks):
        buf = scratch[t]
        for c in range(m):
            buf[c] = 0.0
        for p in range(t * n // nchunks, (t + 1) * n // nchunks):
            i0, j0, fx, fy = _bilinear(x[p, 0], x[p, 1], dx, nx, ny)
            c00 = (i0 * ny + j0) * nk
            c10 = c00 + ny * nk
            for k in range(nk):
                buf[c00 + k] += (1.0 - fx) * (1.0 - fy) * f2[p, k]
                buf[c00 + nk + k] += (1.0 - fx) * fy * f2[p, k]
                buf[c10 + k] += fx * (1.0 - fy) * f2[p, k]
                buf[c10 + nk + k] += fx * fy * f2[p, k]
    sum_private(scratch, out.reshape(m))
