"""Particles of the learned grid simulator: advection by the grid velocity, projection out of solids.

Advection over a sub-step delta with the B-spline interpolant u(x) of one grid velocity
(midpoint rule, RK2): x_mid = x + delta/2 u(x), x_new = x + delta u(x_mid), split into
ceil(max|u| delta / (cfl dx)) equal parts so that no part moves a particle more than cfl cells.

Projection (`project_out_of_solids`): a particle that ends in a solid cell (or beyond the
domain) moves to the nearest point of the nearest free cell of its 3 x 3 neighbourhood, `EPS`
cells inside it; with none free, it goes back to where it started the step. Each projection
counts as one clamp (`clamped_fraction`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from nnsph.grid.bspline import weights_1d
from nnsph.util.fastmath import NAN_SAFE

EPS = 1e-3  # cells inside the free cell a projected particle lands in


@njit(parallel=True, fastmath=NAN_SAFE, cache=True)
def interp_velocity(g, dx, x, out):
    """out [n, 2] = sum_c w_c(x_p) g[c] for g (nx, ny, 2), quadratic B-splines, nodes outside
    the window dropped (as `nnsph.grid.bspline.interp_bspline`, fixed to 2 components); a
    non-finite position gives a NaN velocity (a check downstream sees it)."""
    nx, ny = g.shape[0], g.shape[1]
    inv = 1.0 / dx
    for p in prange(x.shape[0]):
        if not (math.isfinite(x[p, 0]) and math.isfinite(x[p, 1])):
            out[p, 0] = np.nan
            out[p, 1] = np.nan
            continue
        bi, a0, a1, a2, _ = weights_1d(x[p, 0] * inv - 0.5, 2)
        bj, b0, b1, b2, _ = weights_1d(x[p, 1] * inv - 0.5, 2)
        sx = 0.0
        sy = 0.0
        for a in range(3):
            i = bi + a
            if i < 0 or i >= nx:
                continue
            wa = a0 if a == 0 else (a1 if a == 1 else a2)
            for b in range(3):
                j = bj + b
                if j < 0 or j >= ny:
                    continue
                w = wa * (b0 if b == 0 else (b1 if b == 1 else b2))
                sx += w * g[i, j, 0]
                sy += w * g[i, j, 1]
        out[p, 0] = sx
        out[p, 1] = sy


@njit(fastmath=NAN_SAFE, cache=True)
def max_speed(g):
    """Largest |u| [length / s] of a grid velocity g (nx, ny, 2); NaN if any component is
    NaN, inf if any is infinite."""
    m = 0.0
    for i in range(g.shape[0]):
        for j in range(g.shape[1]):
            s = g[i, j, 0] * g[i, j, 0] + g[i, j, 1] * g[i, j, 1]
            if s != s:
                return np.nan
            m = max(m, s)
    return math.sqrt(m)


def n_parts(speed: float, delta: float, cfl: float, dx: float) -> int:
    """Parts an advection sub-step is split into (the flow's CFL)."""
    return max(1, int(math.ceil(speed * delta / (cfl * dx) - 1e-12)))


@njit(parallel=True, fastmath=True, cache=True)
def _axpy(x, a, v, out):
    for p in prange(x.shape[0]):
        out[p, 0] = x[p, 0] + a * v[p, 0]
        out[p, 1] = x[p, 1] + a * v[p, 1]


def advect_rk2(x, g, dx, delta, parts, mid, vel):
    """In place: x [n, 2] (window-local [length]) advected over delta [s] by g (nx, ny, 2) in
    `parts` RK2 parts; mid and vel are [n, 2] scratch."""
    h = delta / parts
    for _ in range(parts):
        interp_velocity(g, dx, x, vel)
        _axpy(x, 0.5 * h, vel, mid)
        interp_velocity(g, dx, mid, vel)
        _axpy(x, h, vel, x)


@njit(fastmath=True, cache=True)
def _free(solid, i, j):
    return 0 <= i < solid.shape[0] and 0 <= j < solid.shape[1] and not solid[i, j]


@njit(parallel=True, fastmath=NAN_SAFE, cache=True)
def project_out_of_solids(x, x_start, solid, dx, clamped):
    """In place on x [n, 2] (scene coordinates [length]); solid (nx, ny) bool of the scene;
    x_start [n, 2] positions at the start of the step; clamped [n] int64 gets 1 where moved.
    A non-finite position stays as it is (the run's NaN check stops it)."""
    nx, ny = solid.shape
    for p in prange(x.shape[0]):
        clamped[p] = 0
        if not (math.isfinite(x[p, 0]) and math.isfinite(x[p, 1])):
            continue
        u = x[p, 0] / dx
        v = x[p, 1] / dx
        i = int(math.floor(u))
        j = int(math.floor(v))
        if _free(solid, i, j):
            continue
        clamped[p] = 1
        best = 1e30
        bu = 0.0
        bv = 0.0
        for di in range(-1, 2):
            for dj in range(-1, 2):
                a = i + di
                b = j + dj
                if not _free(solid, a, b):
                    continue
                cu = min(max(u, a + EPS), a + 1 - EPS)
                cv = min(max(v, b + EPS), b + 1 - EPS)
                d = (cu - u) ** 2 + (cv - v) ** 2
                if d < best:
                    best = d
                    bu = cu
                    bv = cv
        if best < 1e30:
            x[p, 0] = bu * dx
            x[p, 1] = bv * dx
        else:
            x[p, 0] = x_start[p, 0]
            x[p, 1] = x_start[p, 1]


def project(x: np.ndarray, x_start: np.ndarray, solid: np.ndarray, dx: float, clamped: np.ndarray) -> int:
    """`project_out_of_solids`; returns the number of particles moved."""
    project_out_of_solids(x, x_start, solid, dx, clamped)
    return int(clamped.sum())
