"""Solid walls and obstacles: boundary particles, rest-mass calibration, collision enforcement.

Walls and rectangular obstacles are whole grid cells (thesis 4.1.3). They are sampled with
one boundary particle per solid cell centre on the fluid's lattice (Akinci et al. 2012
style), for every solid cell within the kernel support (2 cells) of a non-solid cell, so a
fluid particle next to a wall sees a complete neighbourhood and sums to rest density.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from nnsph.sph.kernel import W_np


def boundary_particles(solid: np.ndarray, dx: float, depth: int = 2) -> np.ndarray:
    """Centres [nb, 2] (length units) of solid cells within `depth` cells of a fluid cell."""
    nx, ny = solid.shape
    fluid = ~solid
    near = np.zeros_like(solid)
    for di in range(-depth, depth + 1):
        for dj in range(-depth, depth + 1):
            shifted = np.zeros_like(fluid)
            src = fluid[max(-di, 0):nx - max(di, 0), max(-dj, 0):ny - max(dj, 0)]
            shifted[max(di, 0):nx - max(-di, 0), max(dj, 0):ny - max(-dj, 0)] = src
            near |= shifted
    i, j = np.nonzero(solid & near)
    return np.stack([(i + 0.5) * dx, (j + 0.5) * dx], axis=1).astype(np.float64)


def lattice_sum(h: float, dx: float) -> float:
    """S = sum_k W(|k dx|) over a square lattice of spacing dx (1.0008 / h^2 for dx = h)."""
    r = int(np.ceil(2 * h / dx)) + 1
    k = np.arange(-r, r + 1) * dx
    X, Y = np.meshgrid(k, k, indexing="ij")
    return float(W_np(np.hypot(X, Y), h).sum())


def particle_mass(rho0: float, h: float, dx: float) -> float:
    """Mass that makes the rest lattice sum to exactly rho0 (not rho0 dx^2, which gives 1.0008 rho0)."""
    return rho0 / lattice_sum(h, dx)


@njit(inline="always", cache=True)
def _solid_at(px, py, solid, inv_dx):
    i = int(np.floor(px * inv_dx))
    j = int(np.floor(py * inv_dx))
    if i < 0 or j < 0 or i >= solid.shape[0] or j >= solid.shape[1]:
        return True
    return solid[i, j]


@njit(parallel=True, cache=True)
def enforce_collisions(x, v, dt, solid, inv_dx, clipped):
    """Zero each velocity component that would carry a particle into a solid cell (thesis 4.4.1).

    Applied after the velocity update and before the position update. A particle outside
    solids stays outside: if the full move x + v dt would still enter a solid, both
    components are zeroed. clipped[n] is set to 1 where anything was zeroed; returns their count.
    """
    n_hit = 0
    for i in prange(x.shape[0]):
        px = x[i, 0]
        py = x[i, 1]
        vx = v[i, 0]
        vy = v[i, 1]
        hit = 0
        if _solid_at(px + vx * dt, py, solid, inv_dx):
            vx = 0.0
            hit = 1
        if _solid_at(px, py + vy * dt, solid, inv_dx):
            vy = 0.0
            hit = 1
        if _solid_at(px + vx * dt, py + vy * dt, solid, inv_dx):
            vx = 0.0
            vy = 0.0
            hit = 1
        v[i, 0] = vx
        v[i, 1] = vy
        clipped[i] = hit
        n_hit += hit
    return n_hit
