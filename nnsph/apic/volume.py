"""Volume correction: holding the rest density that a divergence-free velocity alone drifts from.

A projection keeps div u = 0 on the grid, but particles still drift (discrete advection, the
first-order time step at CFL ~1, particles leaving and filling cells), and nothing pushes the
volume back: the dam break compresses by about half. Two corrections, both on the volume
fraction phi (particles' quadratic B-spline weight sum per cell plus the static share of the
solids, `nnsph.apic.mac.solid_fraction`; 1 in a rest lattice):

1. a divergence target in the projection (Kugelstadt et al. 2019, "Implicit density
   projection for volume conserving liquids", IEEE TVCG, the velocity part; Losasso et al.
   2008): target_c = kappa clip(phi_c - 1, -CLIP, CLIP) / dt in interior cells (the cell and its
   4 neighbours at least INTERIOR full, solids counted full), the compression part
   kappa min(max(phi_c - 1, 0), CLIP) / dt in the other fluid cells (the surface: an
   under-full surface cell is not an error);
2. position shifts down the gradient of the over-density e = phi - 1 (two-sided in interior
   cells, max(e, 0) elsewhere, e of a solid cell = mean of its non-solid neighbours, so walls
   neither attract nor repel): x_p -= beta grad e(x_p), limited to MAX_SHIFT cells, in
   `passes` passes with phi recomputed in between (positions only: velocities stay).

`volume = "idp"` instead (Kugelstadt et al. 2019, the position part): no divergence target and
no shift passes, but a second Poisson solve per sub-step on the particles' new positions,
A lambda = clip(e, -CLIP, CLIP) with the projection's operator (`projection.assemble` with zero
velocities, the same free-surface and wall conditions), and the positions move by
d = -grad lambda (so div d = e: over-full cells spread), bilinearly interpolated, at most
2 MAX_SHIFT cells.
"""

from __future__ import annotations

import math

from numba import njit, prange

from nnsph.apic import FASTMATH
from nnsph.apic.mac import FLUID, SOLID
from nnsph.apic.transfer import linear, pick, weights

INTERIOR, CLIP, MAX_SHIFT = 0.6, 0.5, 0.25


@njit(inline="always", fastmath=FASTMATH, cache=True)
def _interior(phi, flags, i, j, level):
    for di, dj in ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)):
        f = flags[i + di, j + dj]
        if f != SOLID and phi[i + di, j + dj] < level:
            return False
    return True


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def divergence_target(phi, flags, kappa, dt, two_sided, under, out):
    """The projection's divergence target (1.) on fluid cells, 0 elsewhere; an under-full
    interior cell counts with weight `under`."""
    nx, ny = flags.shape
    for i in prange(nx):
        for j in range(ny):
            out[i, j] = 0.0
            if flags[i, j] != FLUID:
                continue
            e = phi[i, j] - 1.0
            if not (two_sided and _interior(phi, flags, i, j, INTERIOR)):
                e = max(e, 0.0)
            elif e < 0.0:
                e *= under
            out[i, j] = kappa * min(max(e, -CLIP), CLIP) / dt


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def over_density(phi, flags, two_sided, under, e):
    """e = phi - 1 (two-sided in interior cells, under-fill weighted by `under`; compression
    only elsewhere), solids mirrored."""
    nx, ny = flags.shape
    for i in prange(nx):
        for j in range(ny):
            if flags[i, j] == SOLID:
                continue
            x = phi[i, j] - 1.0
            if not (two_sided and flags[i, j] == FLUID and _interior(phi, flags, i, j, INTERIOR)):
                x = max(x, 0.0)
            elif x < 0.0:
                x *= under
            e[i, j] = x
    for i in prange(nx):
        for j in range(ny):
            if flags[i, j] != SOLID:
                continue
            s = 0.0
            c = 0
            for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                a = i + di
                b = j + dj
                if 0 <= a < nx and 0 <= b < ny and flags[a, b] != SOLID:
                    s += e[a, b]
                    c += 1
            e[i, j] = s / c if c > 0 else 0.0


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def shift_positions(X, e, beta):
    """x_p -= beta grad e(x_p) (quadratic B-spline gradient of the cell field e), at most
    MAX_SHIFT cells."""
    n0, n1 = e.shape
    for p in prange(X.shape[0]):
        bx, x0, x1, x2, fx = weights(X[p, 0] - 0.5, n0)
        by, y0, y1, y2, fy = weights(X[p, 1] - 0.5, n1)
        gx = 0.0
        gy = 0.0
        for ki in range(3):
            wx = pick(ki, x0, x1, x2)
            dwx = _dpick(ki, fx)
            for kj in range(3):
                wy = pick(kj, y0, y1, y2)
                g = e[bx + ki, by + kj]
                gx += dwx * wy * g
                gy += wx * _dpick(kj, fy) * g
        sx = -beta * gx
        sy = -beta * gy
        m = math.sqrt(sx * sx + sy * sy)
        if m > MAX_SHIFT:
            sx *= MAX_SHIFT / m
            sy *= MAX_SHIFT / m
        X[p, 0] += sx
        X[p, 1] += sy


@njit(inline="always", fastmath=FASTMATH, cache=True)
def _dpick(k, f):
    """d w_k / d x for the quadratic B-spline with node k at offset k - f."""
    if k == 0:
        return -(1.5 - f)
    if k == 1:
        return -2.0 * (f - 1.0)
    return f - 0.5


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def idp_rhs(e, flags, out):
    """The IDP solve's right-hand side: the over-density, clipped to +-CLIP, on fluid cells."""
    nx, ny = flags.shape
    for i in prange(nx):
        for j in range(ny):
            out[i, j] = min(max(e[i, j], -CLIP), CLIP) if flags[i, j] == FLUID else 0.0


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def displace(X, du, dv, limit):
    """x_p += the bilinearly interpolated face displacement (du, dv), at most `limit` cells."""
    for p in prange(X.shape[0]):
        sx = linear(du, X[p, 0], X[p, 1], 0.0, 0.5)
        sy = linear(dv, X[p, 0], X[p, 1], 0.5, 0.0)
        m = math.sqrt(sx * sx + sy * sy)
        if m > limit:
            sx *= limit / m
            sy *= limit / m
        X[p, 0] += sx
        X[p, 1] += sy
