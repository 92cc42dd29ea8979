"""Neighbour-free, compression-only volume corrector (after each learned step).

The walls enter as solid-cell centres splatted once per window, so a fluid at rest against a
wall reads the same grid density as inside. With quadratic B-spline weights w_c:

    rho_c = sum_p w_c(x_p) + sum_b w_c(x_b)                (x_b: centres of solid cells)
    p_c   = max(rho_c - 1, 0)                              (compression only)
    x_p  <- x_p - beta grad( sum_c p_c w_c )(x_p)          (beta [length^2])

repeated `iterations` times (the position-based shift of Neural SPH's relaxation, Toshev et
al. 2024, with a grid density instead of an SPH sum). A lattice of one particle per cell reads
rho = 1 and does not move; only a compressed region (rho > 1) expands. `iterations = 0` turns
it off.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from nnsph.grid.bspline import grad_interp_bspline, splat_bspline


def solid_density(solid_window: np.ndarray, dx: float, scratch: np.ndarray) -> np.ndarray:
    """sum_b w_c(x_b) (nx, ny) of the solid cells' centres of a window (flags (nx, ny))."""
    i, j = np.nonzero(solid_window > 0.5)
    xb = np.stack([(i + 0.5) * dx, (j + 0.5) * dx], axis=1).astype(np.float64)
    out = np.zeros(solid_window.shape)
    if len(xb):
        splat_bspline(xb, np.ones(len(xb)), dx, out, scratch[:, :out.size], 2)
    return out


@njit(parallel=True, fastmath=True, cache=True)
def compression(rho, rho_solid, p):
    """p (nx, ny) = max(rho + rho_solid - 1, 0)."""
    nx, ny = rho.shape
    for i in prange(nx):
        for j in range(ny):
            p[i, j] = max(rho[i, j] + rho_solid[i, j] - 1.0, 0.0)


@njit(parallel=True, fastmath=True, cache=True)
def _shift(x, grad, beta):
    for k in prange(x.shape[0]):
        x[k, 0] -= beta * grad[k, 0]
        x[k, 1] -= beta * grad[k, 1]


def correct_volume(x_local: np.ndarray, rho_solid: np.ndarray, dx: float, iterations: int, beta: float,
                   ones: np.ndarray, rho: np.ndarray, p: np.ndarray, grad: np.ndarray,
                   scratch: np.ndarray) -> None:
    """In place on window-local positions x_local [n, 2] [length]: `iterations` shifts of the
    module docstring. rho, p (nx, ny) and grad [n, 2] are scratch; ones [n] of 1.0."""
    for _ in range(iterations):
        splat_bspline(x_local, ones, dx, rho, scratch[:, :rho.size], 2)
        compression(rho, rho_solid, p)
        grad_interp_bspline(p, dx, x_local, grad, 2)
        _shift(x_local, grad, beta)
