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

Walls ("neumann", the default): a solid cell's p_c is the mean of its open 4-neighbours' p,
so dp/dn = 0 at a wall face (the pressure-projection wall condition) and a compressed fluid
spreads along the wall, not into it. With "density" a solid cell keeps its own p_c, which is
lower than the fluid's beside it (a wall cell reads 1 - 1/8 + the fluid's spill, and less at
the domain edge), so a compressed fluid is pushed into the wall and projected back out.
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


WALLS = ("neumann", "density")


def wall_stencil(solid_window: np.ndarray, walls: str = "neumann") -> tuple[np.ndarray, np.ndarray]:
    """(nbr, wt), both (nx * ny, 4), on the window's flattened cells (row-major, (nx, ny)):
    p_c <- sum_k wt[c, k] p[nbr[c, k]]. An open cell keeps its value; with walls = "neumann"
    a solid cell takes the mean of its open 4-neighbours (0 if it has none), with "density"
    its own value."""
    if walls not in WALLS:
        raise ValueError(f"walls must be one of {WALLS}, got {walls!r}")
    nx, ny = solid_window.shape
    solid = solid_window > 0.5
    idx = np.arange(nx * ny).reshape(nx, ny)
    nbr = np.repeat(idx.reshape(-1, 1), 4, axis=1)
    wt = np.zeros((nx * ny, 4))
    wt[:, 0] = 1.0
    if walls == "density":
        return nbr, wt
    pad_idx = np.pad(idx, 1, constant_values=-1)
    pad_open = np.pad(~solid, 1, constant_values=False)
    shifts = ((0, 1), (2, 1), (1, 0), (1, 2))  # -x, +x, -y, +y in the padded arrays
    n_open = sum(pad_open[a:a + nx, b:b + ny].astype(float) for a, b in shifts)
    for k, (a, b) in enumerate(shifts):
        is_open = pad_open[a:a + nx, b:b + ny]
        take = solid & is_open
        nbr[:, k] = np.where(take, pad_idx[a:a + nx, b:b + ny], idx).reshape(-1)
        wt[:, k] = np.where(solid, np.where(take, 1.0 / np.maximum(n_open, 1.0), 0.0), wt[:, k].reshape(nx, ny)).reshape(-1)
    return nbr, wt


@njit(parallel=True, fastmath=True, cache=True)
def apply_walls(p, nbr, wt, out):
    """out (nx * ny,) = sum_k wt[:, k] p[nbr[:, k]] of p (nx * ny,) (`wall_stencil`)."""
    for c in prange(p.shape[0]):
        acc = 0.0
        for k in range(4):
            acc += wt[c, k] * p[nbr[c, k]]
        out[c] = acc


@njit(parallel=True, fastmath=True, cache=True)
def _shift(x, grad, beta):
    for k in prange(x.shape[0]):
        x[k, 0] -= beta * grad[k, 0]
        x[k, 1] -= beta * grad[k, 1]


def correct_volume(x_local: np.ndarray, rho_solid: np.ndarray, dx: float, iterations: int, beta: float,
                   ones: np.ndarray, rho: np.ndarray, p: np.ndarray, grad: np.ndarray,
                   scratch: np.ndarray, stencil: tuple[np.ndarray, np.ndarray]) -> None:
    """In place on window-local positions x_local [n, 2] [length]: `iterations` shifts of the
    module docstring, walls by `stencil` (`wall_stencil`). rho, p (nx, ny) and grad [n, 2] are
    scratch; ones [n] of 1.0."""
    nbr, wt = stencil
    for _ in range(iterations):
        splat_bspline(x_local, ones, dx, rho, scratch[:, :rho.size], 2)
        compression(rho, rho_solid, rho)
        apply_walls(rho.reshape(-1), nbr, wt, p.reshape(-1))
        grad_interp_bspline(p, dx, x_local, grad, 2)
        _shift(x_local, grad, beta)
