"""Multigrid-preconditioned CG for the projection (McAdams, Sifakis & Teran 2010, "A parallel
multigrid Poisson solver for fluids simulation on large grids", SCA), the alternative to
MIC(0)-PCG for large grids (`APICOptions.pressure_solver`).

The system is `projection.assemble`'s (compact fluid-cell vectors). The preconditioner is one
V-cycle on a hierarchy of cell grids: level 0 is the scene's grid with the assembled diagonal
(ghost-fluid terms included); a coarse cell is AIR (Dirichlet) if any of its 2 x 2 children is
air, else FLUID if any child is fluid, else SOLID (McAdams et al.), with the direct 5-point
operator of the coarse grid (diag = non-solid neighbours); from PARALLEL_CELLS cells a level's
smoothing, restriction and prolongation, and the CG vector operations, run on all threads.
Restriction sums the children's residuals, prolongation copies a coarse correction to its fluid
children (the unscaled operators make A_2h e = sum r the coarse equation), smoothing is red-
black Gauss-Seidel (red, black before the coarse correction, black, red after: the V-cycle is
symmetric, as CG needs), the coarsest level gets COARSE_SWEEPS symmetric sweeps. Levels are
packed into flat arrays with offsets.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from nnsph.apic import FASTMATH
from nnsph.apic.mac import AIR, FLUID, SOLID
from nnsph.apic.pcg import PARALLEL_CELLS, _apply_A_par, _dot, _dot_par, _search_par, _update, \
    _update_par, apply_A

SWEEPS, COARSE_SWEEPS, MIN_CELLS = 2, 10, 4


class Hierarchy:
    """Flat buffers of the grid levels of an nx x ny grid (coarsened while both sides stay >=
    MIN_CELLS), each level padded by a ring of solid cells: the smoother needs no bounds checks,
    and a zero inverse diagonal off the fluid keeps x = 0 there without a branch."""

    def __init__(self, nx: int, ny: int):
        shapes = [(nx, ny)]
        while min(shapes[-1]) // 2 >= MIN_CELLS:
            a, b = shapes[-1]
            shapes.append(((a + 1) // 2, (b + 1) // 2))
        self.shape = np.array(shapes, np.int64)
        self.off = np.concatenate([[0], np.cumsum([(a + 2) * (b + 2) for a, b in shapes])]).astype(np.int64)
        n = int(self.off[-1])
        self.flags, self.diag, self.inv = np.zeros(n, np.int8), np.zeros(n), np.zeros(n)
        self.box = np.zeros((len(shapes), 4), np.int64)  # each level's fluid box (i0, i1, j0, j1)
        self.x, self.b, self.r = np.zeros(n), np.zeros(n), np.zeros(n)


@njit(inline="always", fastmath=FASTMATH, cache=True)
def _at(o, ny, i, j):
    """Flat index of cell (i, j) of a level at offset o with ny cells per column (padded)."""
    return o + (i + 1) * (ny + 2) + j + 1


@njit(fastmath=FASTMATH, cache=True)
def build(flags0, m, cells, diag0, shape, off, box, flags, diag, inv):
    """Level 0 from the grid flags and the assembled diagonal; the coarse levels' flags and
    diagonals; inv = 1 / diag on fluid cells, 0 elsewhere (the padding ring is SOLID); box[lv]
    = (i0, i1, j0, j1), the level's fluid cells' bounding box (the V-cycle works only there)."""
    flags[:] = SOLID
    diag[:] = 0.0
    inv[:] = 0.0
    nx, ny = flags0.shape
    for i in range(nx):
        for j in range(ny):
            flags[_at(0, ny, i, j)] = flags0[i, j]
    for k in range(m):
        c = _at(0, ny, cells[k, 0], cells[k, 1])
        diag[c] = diag0[k]
        inv[c] = 1.0 / diag0[k]
    for lv in range(1, shape.shape[0]):
        fx, fy = shape[lv - 1, 0], shape[lv - 1, 1]
        cx, cy = shape[lv, 0], shape[lv, 1]
        fo, co = off[lv - 1], off[lv]
        for i in range(cx):
            for j in range(cy):
                air = False
                fluid = False
                for a in range(2 * i, min(2 * i + 2, fx)):
                    for b in range(2 * j, min(2 * j + 2, fy)):
                        f = flags[_at(fo, fy, a, b)]
                        air |= f == AIR
                        fluid |= f == FLUID
                flags[_at(co, cy, i, j)] = AIR if air else (FLUID if fluid else SOLID)
        for i in range(cx):
            for j in range(cy):
                c = _at(co, cy, i, j)
                if flags[c] != FLUID:
                    continue
                d = 0.0
                for nb in (c - cy - 2, c + cy + 2, c - 1, c + 1):
                    if flags[nb] != SOLID:
                        d += 1.0
                diag[c] = d
                inv[c] = 1.0 / d
    for lv in range(shape.shape[0]):
        nxl, nyl, o = shape[lv, 0], shape[lv, 1], off[lv]
        box[lv, 0] = nxl
        box[lv, 1] = 0
        box[lv, 2] = nyl
        box[lv, 3] = 0
        for i in range(nxl):
            for j in range(nyl):
                if flags[_at(o, nyl, i, j)] == FLUID:
                    box[lv, 0] = min(box[lv, 0], i)
                    box[lv, 1] = max(box[lv, 1], i + 1)
                    box[lv, 2] = min(box[lv, 2], j)
                    box[lv, 3] = max(box[lv, 3], j + 1)
        if box[lv, 1] == 0:
            box[lv, 0] = box[lv, 1] = box[lv, 2] = box[lv, 3] = 0


@njit(fastmath=FASTMATH, cache=True)
def _gs_serial(inv, x, b, o, nyl, colour, i0, i1, j0, j1):
    w = nyl + 2
    for i in range(i0, i1):
        c0 = _at(o, nyl, i, 0)
        for j in range(j0 + (colour - i - j0) % 2, j1, 2):  # the cells with (i + j) % 2 == colour
            c = c0 + j
            x[c] = (b[c] + x[c - w] + x[c + w] + x[c - 1] + x[c + 1]) * inv[c]


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def _gs_parallel(inv, x, b, o, nyl, colour, i0, i1, j0, j1):
    w = nyl + 2
    for i in prange(i0, i1):  # one colour's cells depend only on the other colour's
        c0 = _at(o, nyl, i, 0)
        for j in range(j0 + (colour - i - j0) % 2, j1, 2):  # the cells with (i + j) % 2 == colour
            c = c0 + j
            x[c] = (b[c] + x[c - w] + x[c + w] + x[c - 1] + x[c + 1]) * inv[c]


@njit(fastmath=FASTMATH, cache=True)
def _gs(inv, x, b, o, nyl, colour, box):
    """One red-black Gauss-Seidel half-sweep over the level's fluid box (x = 0 stays off the
    fluid: inv = 0 there); on all threads from PARALLEL_CELLS cells."""
    i0, i1, j0, j1 = box[0], box[1], box[2], box[3]
    if (i1 - i0) * (j1 - j0) >= PARALLEL_CELLS:
        _gs_parallel(inv, x, b, o, nyl, colour, i0, i1, j0, j1)
    else:
        _gs_serial(inv, x, b, o, nyl, colour, i0, i1, j0, j1)


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def _restrict(diag, inv, x, b, o, nxl, nyl, co, cy, cbox):
    """Coarse b = sum of the fine fluid children's residuals (gathered per coarse cell of the
    coarse level's fluid box: a coarse fluid cell has fluid children)."""
    w = nyl + 2
    for ci in prange(cbox[0], cbox[1]):
        for cj in range(cbox[2], cbox[3]):
            s = 0.0
            for i in range(2 * ci, min(2 * ci + 2, nxl)):
                for j in range(2 * cj, min(2 * cj + 2, nyl)):
                    c = _at(o, nyl, i, j)
                    if inv[c] != 0.0:
                        s += b[c] - diag[c] * x[c] + x[c - w] + x[c + w] + x[c - 1] + x[c + 1]
            b[_at(co, cy, ci, cj)] = s


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def _prolong(inv, x, o, nyl, co, cy, box):
    for i in prange(box[0], box[1]):
        c0 = _at(o, nyl, i, 0)
        for j in range(box[2], box[3]):
            c = c0 + j
            if inv[c] != 0.0:
                x[c] += x[_at(co, cy, i // 2, j // 2)]


@njit(fastmath=FASTMATH, cache=True)
def vcycle(shape, off, box, flags, diag, inv, x, b, r):
    """x = V-cycle(b) on all levels (b of level 0 given; the others are computed)."""
    nlev = shape.shape[0]
    for lv in range(nlev):
        nxl, nyl, o = shape[lv, 0], shape[lv, 1], off[lv]
        x[o:off[lv + 1]] = 0.0
        if lv == nlev - 1:
            for _ in range(COARSE_SWEEPS):
                _gs(inv, x, b, o, nyl, 0, box[lv])
                _gs(inv, x, b, o, nyl, 1, box[lv])
                _gs(inv, x, b, o, nyl, 1, box[lv])
                _gs(inv, x, b, o, nyl, 0, box[lv])
            break
        for _ in range(SWEEPS):
            _gs(inv, x, b, o, nyl, 0, box[lv])
            _gs(inv, x, b, o, nyl, 1, box[lv])
        _restrict(diag, inv, x, b, o, nxl, nyl, off[lv + 1], shape[lv + 1, 1], box[lv + 1])
    for lv in range(nlev - 2, -1, -1):
        nyl, o = shape[lv, 1], off[lv]
        _prolong(inv, x, o, nyl, off[lv + 1], shape[lv + 1, 1], box[lv])
        for _ in range(SWEEPS):
            _gs(inv, x, b, o, nyl, 1, box[lv])
            _gs(inv, x, b, o, nyl, 0, box[lv])


@njit(fastmath=FASTMATH, cache=True)
def _precon(m, cells, ny, shape, off, box, flags, diag, inv, x, b, r, rin, z):
    b[:off[1]] = 0.0
    for k in range(m):
        b[_at(0, ny, cells[k, 0], cells[k, 1])] = rin[k]
    vcycle(shape, off, box, flags, diag, inv, x, b, r)
    for k in range(m):
        z[k] = x[_at(0, ny, cells[k, 0], cells[k, 1])]


@njit(fastmath=FASTMATH, cache=True)
def mgpcg(flags0, m, cells, nbr, diag0, bvec, q, r, z, s, tmp, shape, off, box, flags, diag, inv, x, b, rr, tol,
          max_iter,
          warm=False):
    """Multigrid-preconditioned CG for A q = b (as `projection.pcg`: same returns)."""
    ny = flags0.shape[1]
    build(flags0, m, cells, diag0, shape, off, box, flags, diag, inv)
    bmax = 0.0
    for k in range(m):
        bmax = max(bmax, abs(bvec[k]))
    if warm:
        apply_A(m, nbr, diag0, q, r)
        for k in range(m):
            r[k] = bvec[k] - r[k]
    else:
        for k in range(m):
            q[k] = 0.0
            r[k] = bvec[k]
    if not bmax > 0.0:
        for k in range(m):
            q[k] = 0.0
        return 0, 0.0 if bmax == 0.0 else bmax
    rmax = 0.0
    for k in range(m):
        rmax = max(rmax, abs(r[k]))
    if rmax <= tol * bmax:
        return 0, rmax / bmax
    _precon(m, cells, ny, shape, off, box, flags, diag, inv, x, b, rr, r, z)
    sigma = 0.0
    for k in range(m):
        s[k] = z[k]
        sigma += z[k] * r[k]
    par = m >= PARALLEL_CELLS
    for it in range(1, max_iter + 1):
        if par:
            _apply_A_par(m, nbr, diag0, s, z)
            alpha = sigma / _dot_par(m, z, s)
            rmax = _update_par(m, q, r, s, z, alpha)
        else:
            apply_A(m, nbr, diag0, s, z)
            alpha = sigma / _dot(m, z, s)
            rmax = _update(m, q, r, s, z, alpha)
        if rmax <= tol * bmax or not rmax == rmax:
            return it, rmax / bmax
        _precon(m, cells, ny, shape, off, box, flags, diag, inv, x, b, rr, r, z)
        sigma_new = _dot_par(m, z, r) if par else _dot(m, z, r)
        beta = sigma_new / sigma
        sigma = sigma_new
        if par:
            _search_par(m, s, z, beta)
        else:
            for k in range(m):
                s[k] = z[k] + beta * s[k]
    return -1, rmax / bmax
