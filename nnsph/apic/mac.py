"""The MAC grid on the scene's cells (Harlow & Welch 1965; Bridson 2015, ch. 2).

Everything here is in cell units: a cell (i, j) covers [i, i + 1) x [j, j + 1), u[i, j] lives
on the vertical face at (i, j + 1/2) (shape (nx + 1, ny)), v[i, j] on the horizontal face at
(i + 1/2, j) (shape (nx, ny + 1)). Cell flags: SOLID from the scene's flag grid (walls and
obstacles), FLUID where the quadratic B-spline volume fraction of the particles exceeds
`FLUID_FRACTION`, AIR otherwise. A face touching a solid cell is a solid face: no flow into the solid
(free slip); beside an AIR cell, and on a ceiling (gravity pointing away from the solid),
flow away from it is kept (u . n >= 0 with n the solid's normal; Bridson 2015, 5.1, the
separating wall); beside a FLUID cell on a floor or a side wall the face stays 0, so the
particles' noise pumps no fluid in through the floor. A solid face held at exactly 0 pins the normal
velocity of every particle within its quadratic stencil (1.5 cells): a particle that touched
the ceiling then never fell again. A face is valid when particles gave it mass or it is a
solid face; the others get velocities by extrapolation (`extrapolate`).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from nnsph.apic import FASTMATH

AIR, FLUID, SOLID = 0, 1, 2
# face states: no velocity yet, own velocity (mass from particles), solid face, extrapolated,
# inside a solid (no velocity yet; extrapolated like NONE, a ghost at rest for no-slip viscosity)
NONE, OWN, WALL, FILLED, INSIDE = 0, 1, 2, 3, 4
FLUID_FRACTION = 0.3


def solid_flags(solid: np.ndarray) -> np.ndarray:
    """Cell flags [nx, ny] int8 with the scene's solids (`Scene.solid_mask()`) marked SOLID."""
    return np.where(solid, SOLID, AIR).astype(np.int8)


def solid_fraction(solid: np.ndarray) -> np.ndarray:
    """Static volume fraction [nx, ny] that solid cells lend their neighbours: the quadratic
    B-spline weights (1/8, 3/4, 1/8 per axis) of one particle per solid cell centre. Added to the
    particles' fraction, a rest lattice beside a wall reads 1 as in the interior (without it
    the wall row reads 7/8 and a two-sided volume term pulls fluid into the walls)."""
    w = np.array([0.125, 0.75, 0.125])
    s = solid.astype(np.float64)
    pad = np.pad(s, 1, mode="edge")
    out = np.zeros_like(s)
    nx, ny = s.shape
    for a in range(3):
        for b in range(3):
            out += w[a] * w[b] * pad[a:a + nx, b:b + ny]
    return out


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def classify(phi, flags, threshold):
    """Non-solid cells with particle volume fraction phi > threshold become FLUID, else AIR."""
    nx, ny = flags.shape
    for i in prange(nx):
        for j in range(ny):
            if flags[i, j] != SOLID:
                flags[i, j] = FLUID if phi[i, j] > threshold else AIR


@njit(inline="always", fastmath=FASTMATH, cache=True)
def _opens(a, b, g):
    """Whether the solid face between cells a, b (one SOLID) may carry flow away from the solid:
    beside an AIR cell, or where gravity (g, along the face's axis) points away from the solid
    (a ceiling: a jet that hit it falls off again)."""
    other = b if a == SOLID else a
    away = 1.0 if a == SOLID else -1.0
    return other == AIR or away * g > 0.0


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def normalize_faces(mom, mass, flags, axis, g, u, valid):
    """u = momentum / mass where a face got mass, 0 elsewhere; solid faces (axis 0: vertical
    faces, between cells (i - 1, j) and (i, j); axis 1: horizontal) are 0 and valid."""
    n0, n1 = u.shape
    nx, ny = flags.shape
    for i in prange(n0):
        for j in range(n1):
            if axis == 0:
                a = flags[i - 1, j] if i > 0 else SOLID
                b = flags[i, j] if i < nx else SOLID
            else:
                a = flags[i, j - 1] if j > 0 else SOLID
                b = flags[i, j] if j < ny else SOLID
            if a == SOLID and b == SOLID:
                u[i, j] = 0.0
                valid[i, j] = INSIDE  # extrapolated from the fluid side (free slip)
            elif a == SOLID or b == SOLID:
                w = mom[i, j] / mass[i, j] if mass[i, j] > 1e-9 and _opens(a, b, g) else 0.0
                u[i, j] = max(w, 0.0) if a == SOLID else min(w, 0.0)  # only away from the solid
                valid[i, j] = WALL
            elif mass[i, j] > 1e-9:
                u[i, j] = mom[i, j] / mass[i, j]
                valid[i, j] = OWN
            else:
                u[i, j] = 0.0
                valid[i, j] = NONE


@njit(inline="always", fastmath=FASTMATH, cache=True)
def _source(state):
    return state == OWN or state == FILLED


@njit(fastmath=FASTMATH, cache=True)
def extrapolate(u, u_old, valid, mark, layers):
    """Fill invalid faces, `layers` rings deep, with the mean of their valid 4-neighbours (same
    component), in u and (so a FLIP difference is 0 there) u_old; filled faces become valid
    (3) for the next ring. `mark` is scratch of u's shape."""
    n0, n1 = u.shape
    for _ in range(layers):
        for i in range(n0):
            for j in range(n1):
                mark[i, j] = 0
                if valid[i, j] != NONE and valid[i, j] != INSIDE:
                    continue
                s = 0.0
                c = 0
                if i > 0 and _source(valid[i - 1, j]):
                    s += u[i - 1, j]
                    c += 1
                if i < n0 - 1 and _source(valid[i + 1, j]):
                    s += u[i + 1, j]
                    c += 1
                if j > 0 and _source(valid[i, j - 1]):
                    s += u[i, j - 1]
                    c += 1
                if j < n1 - 1 and _source(valid[i, j + 1]):
                    s += u[i, j + 1]
                    c += 1
                if c > 0:
                    u[i, j] = s / c
                    u_old[i, j] = u[i, j]
                    mark[i, j] = 1
        for i in range(n0):
            for j in range(n1):
                if mark[i, j]:
                    valid[i, j] = FILLED


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def add_body_force(u, valid, a):
    """u += a on every face with a velocity of its own (valid 1), not on solid faces."""
    n0, n1 = u.shape
    for i in prange(n0):
        for j in range(n1):
            if valid[i, j] == OWN:
                u[i, j] += a


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def add_body_force_solid(u, valid, flags, axis, a):
    """u += a on solid faces (valid 2), then again only away from the solid: gravity pulls a
    particle off the ceiling, not into the floor."""
    n0, n1 = u.shape
    nx, ny = flags.shape
    for i in prange(n0):
        for j in range(n1):
            if valid[i, j] != WALL:
                continue
            lo = (flags[i - 1, j] if i > 0 else SOLID) if axis == 0 else (flags[i, j - 1] if j > 0 else SOLID)
            hi = (flags[i, j] if i < nx else SOLID) if axis == 0 else (flags[i, j] if j < ny else SOLID)
            if not _opens(lo, hi, a):
                continue  # closed (u = 0): beside a fluid cell on a floor or a side wall
            w = u[i, j] + a
            u[i, j] = max(w, 0.0) if lo == SOLID else min(w, 0.0)
