"""Anti-clumping: push apart particle pairs closer than R0 cells (once per frame).

A grid solver sees only cell means, so particles drift into pairs and lines within a cell
with nothing to separate them (the nearest-neighbour distance's 5% quantile falls below half a
cell). Each particle of a pair at distance r < R0 moves STRENGTH (R0 - r) / 2 away from the
other, summed over its close pairs and limited to R0 / 2: a symmetric, momentum-free position
correction. Pairs come from a cell list (cells of one grid cell >= R0, a counting sort),
gathered per particle, so no thread writes another's particle.
"""

from __future__ import annotations

import math

from numba import njit, prange

from nnsph.apic import FASTMATH

R0, STRENGTH = 0.7, 1.0


@njit(fastmath=FASTMATH, cache=True)
def cell_sort(X, nx, ny, start, order):
    """Counting sort of the particles by grid cell: order[start[c]:start[c + 1]] lists cell c."""
    start[:] = 0
    n = X.shape[0]
    for p in range(n):
        i = min(max(int(X[p, 0]), 0), nx - 1)
        j = min(max(int(X[p, 1]), 0), ny - 1)
        start[i * ny + j + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    # fill with a running cursor per cell (start[c] .. start[c + 1]), restored afterwards
    for p in range(n):
        i = min(max(int(X[p, 0]), 0), nx - 1)
        j = min(max(int(X[p, 1]), 0), ny - 1)
        c = i * ny + j
        order[start[c]] = p
        start[c] += 1
    for c in range(nx * ny, 0, -1):
        start[c] = start[c - 1]
    start[0] = 0


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def push_apart(X, nx, ny, start, order, r0, strength, dX):
    """dX = the push-apart displacement of every particle; returns the number of close pairs."""
    n_close = 0
    for p in prange(X.shape[0]):
        px = X[p, 0]
        py = X[p, 1]
        ci = min(max(int(px), 0), nx - 1)
        cj = min(max(int(py), 0), ny - 1)
        sx = 0.0
        sy = 0.0
        for i in range(max(ci - 1, 0), min(ci + 2, nx)):
            for j in range(max(cj - 1, 0), min(cj + 2, ny)):
                c = i * ny + j
                for k in range(start[c], start[c + 1]):
                    q = order[k]
                    if q == p:
                        continue
                    rx = px - X[q, 0]
                    ry = py - X[q, 1]
                    r2 = rx * rx + ry * ry
                    if r2 >= r0 * r0:
                        continue
                    n_close += 1
                    r = math.sqrt(r2)
                    if r < 1e-9:  # coincident: split along a direction fixed by the pair's order
                        rx = 1.0 if p < q else -1.0
                        ry = 0.0
                        r = 1.0
                        d = r0
                    else:
                        d = r0 - r
                    s = 0.5 * strength * d / r
                    sx += s * rx
                    sy += s * ry
        m = math.sqrt(sx * sx + sy * sy)
        if m > 0.5 * r0:
            sx *= 0.5 * r0 / m
            sy *= 0.5 * r0 / m
        dX[p, 0] = sx
        dX[p, 1] = sy
    return n_close // 2


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def add_rows(X, dX):
    for p in prange(X.shape[0]):
        X[p, 0] += dX[p, 0]
        X[p, 1] += dX[p, 1]
