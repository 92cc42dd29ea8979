"""Particle motion and walls.

Particles move with the grid velocity interpolated at their position (`transfer.g2p`'s Vg:
the divergence-free field, also for FLIP, whose particle velocity carries noise; Bridson 2015,
7.6), by the trapezoidal rule x += dt (Vg_prev + Vg) / 2 over the sub-step (at most `cfl`
cells), with Vg_prev the grid velocity the particle had at the start of the step: exact for
a constant acceleration (a free fall is x0 + v0 t + g t^2 / 2 to round-off, whatever the
sub-steps). A particle that ends in a solid
cell is moved to the nearest point of the nearest non-solid cell, MARGIN cells inside it
(the solid's normal for a flat wall, the corner's diagonal at a corner), and its velocity
loses the component into the solid; each such particle-step counts in n_clipped.

MARGIN is a small fraction of a cell, not a fixed layer: a clipped particle sits just off the
wall and the volume shifts (`volume`) and the push-apart (`clumping`) spread it again, so no
line of particles forms on a wall (the prototype's defect: particles clamped to exactly the
wall surface, where the wall face's zero normal velocity then held them).
"""

from __future__ import annotations

import math

from numba import njit, prange

from nnsph.apic import FASTMATH

MARGIN = 0.05
SEARCH = 4  # cells searched around a particle for a way out of a solid


@njit(inline="always", fastmath=FASTMATH, cache=True)
def _push_out(X, V, p, solid):
    nx, ny = solid.shape
    px = X[p, 0]
    py = X[p, 1]
    ci = int(math.floor(px))
    cj = int(math.floor(py))
    if 0 <= ci < nx and 0 <= cj < ny and not solid[ci, cj]:
        return 0
    best = 1e30
    bx = px
    by = py
    for i in range(max(ci - SEARCH, 0), min(ci + SEARCH + 1, nx)):
        for j in range(max(cj - SEARCH, 0), min(cj + SEARCH + 1, ny)):
            if solid[i, j]:
                continue
            qx = min(max(px, i + MARGIN), i + 1.0 - MARGIN)
            qy = min(max(py, j + MARGIN), j + 1.0 - MARGIN)
            d = (qx - px) ** 2 + (qy - py) ** 2
            if d < best:
                best = d
                bx = qx
                by = qy
    nxv = bx - px
    nyv = by - py
    m = math.sqrt(nxv * nxv + nyv * nyv)
    if m > 0.0:
        nxv /= m
        nyv /= m
        vn = V[p, 0] * nxv + V[p, 1] * nyv
        if vn < 0.0:
            V[p, 0] -= vn * nxv
            V[p, 1] -= vn * nyv
    X[p, 0] = bx
    X[p, 1] = by
    return 1


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def advect(X, V, Vg_prev, Vg, dt, solid):
    """x += dt (Vg_prev + Vg) / 2, then out of the solids; Vg_prev = Vg for the next step;
    returns the number of particles moved out."""
    n_clipped = 0
    h = 0.5 * dt
    for p in prange(X.shape[0]):
        X[p, 0] += h * (Vg_prev[p, 0] + Vg[p, 0])
        X[p, 1] += h * (Vg_prev[p, 1] + Vg[p, 1])
        Vg_prev[p, 0] = Vg[p, 0]
        Vg_prev[p, 1] = Vg[p, 1]
        n_clipped += _push_out(X, V, p, solid)
    return n_clipped


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def keep_out(X, V, solid):
    """Move particles that a position correction put into a solid back out; returns their count."""
    n = 0
    for p in prange(X.shape[0]):
        n += _push_out(X, V, p, solid)
    return n


@njit(parallel=True, fastmath=False, cache=True)  # FASTMATH's set together folds isfinite to True
def health(X, V):
    """(number of particles with a non-finite position or velocity, max speed, first bad index)."""
    n_bad = 0
    vmax = 0.0
    first = -1
    for p in prange(X.shape[0]):
        a = X[p, 0] + X[p, 1] + V[p, 0] + V[p, 1]
        if not math.isfinite(a):
            n_bad += 1
        else:
            vmax = max(vmax, math.sqrt(V[p, 0] ** 2 + V[p, 1] ** 2))
    if n_bad:
        for p in range(X.shape[0]):
            if not math.isfinite(X[p, 0] + X[p, 1] + V[p, 0] + V[p, 1]):
                first = p
                break
    return n_bad, vmax, first
