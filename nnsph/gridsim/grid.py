"""Grid state of the learned grid simulator: the fluid's window, B-spline transfers, no-penetration.

Window: the fluid's bounding box in cells, padded by `pad` cells and clipped to the domain, then
widened symmetrically to a multiple of `multiple` cells (the U-Net's pooling); cells beyond the
domain count as solid. Nodes are the window's cell centres (`nnsph.grid.bspline` conventions).

State on the window's nodes c, with quadratic B-spline weights w_c(x) (partition of unity),
for particles with step-average velocity V_p and previous step-average velocity V'_p:

    phi_c = sum_p w_c(x_p)                          volume fraction (1 for one particle per cell)
    U_c   = sum_p w_c(x_p) V_p  / phi_c             velocity [length / s] (0 where phi_c = 0)
    U'_c  = sum_p w_c(x_p) V'_p / phi_c             previous velocity (history)
    s_c   = 1 in solid cells, else 0

Empty nodes next to the fluid get the mean U, U' of their 3 x 3 fluid neighbours
(`extrapolate`, one layer), so a particle whose stencil moves onto a node it did not splat to
during advection reads the fluid's velocity there, not zero.

No-penetration on the grid (`no_penetration`): u = 0 in solid cells; a fluid cell with a solid
neighbour at +x keeps u_x <= 0, at -x u_x >= 0, likewise in y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from nnsph.grid.bspline import make_scratch, splat_bspline

PHI_EMPTY = 1e-9  # volume fraction below which a node holds no fluid


@dataclass(frozen=True)
class Window:
    """Cells [i0, i0 + nx) x [j0, j0 + ny) of the scene's grid (may reach beyond it)."""

    i0: int
    j0: int
    nx: int
    ny: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.nx, self.ny


def _axis(lo: float, hi: float, n: int, pad: int, multiple: int) -> tuple[int, int]:
    a = max(int(math.floor(lo)) - pad, 0)
    b = min(int(math.ceil(hi)) + pad, n)
    width = b - a
    full = -(-width // multiple) * multiple
    extra = full - width
    a -= extra // 2
    return a, full


def fluid_window(x: np.ndarray, dx: float, shape: tuple[int, int], pad: int, multiple: int) -> Window:
    """The window of fluid positions x [n, 2] [length] on a scene grid of `shape` cells."""
    lo = x.min(axis=0) / dx
    hi = x.max(axis=0) / dx
    i0, nx = _axis(lo[0], hi[0], shape[0], pad, multiple)
    j0, ny = _axis(lo[1], hi[1], shape[1], pad, multiple)
    return Window(i0, j0, nx, ny)


def window_solid(solid: np.ndarray, w: Window) -> np.ndarray:
    """Solid flags (w.nx, w.ny) float64 of the window; cells beyond the domain are solid."""
    out = np.ones(w.shape)
    nx, ny = solid.shape
    a0, a1 = max(w.i0, 0), min(w.i0 + w.nx, nx)
    b0, b1 = max(w.j0, 0), min(w.j0 + w.ny, ny)
    out[a0 - w.i0:a1 - w.i0, b0 - w.j0:b1 - w.j0] = solid[a0:a1, b0:b1]
    return out


@njit(parallel=True, fastmath=True, cache=True)
def normalise_state(acc, phi, u, u_prev):
    """From the splat acc (nx, ny, 5) of [1, V, V'] : phi (nx, ny), U, U' (nx, ny, 2)."""
    nx, ny = phi.shape
    for i in prange(nx):
        for j in range(ny):
            m = acc[i, j, 0]
            phi[i, j] = m
            inv = 1.0 / m if m > PHI_EMPTY else 0.0
            u[i, j, 0] = acc[i, j, 1] * inv
            u[i, j, 1] = acc[i, j, 2] * inv
            u_prev[i, j, 0] = acc[i, j, 3] * inv
            u_prev[i, j, 1] = acc[i, j, 4] * inv


@njit(parallel=True, fastmath=True, cache=True)
def no_penetration(u, solid):
    """In place on u (k, nx, ny, 2) (k grid velocities): zero in solid cells, no component
    into a solid neighbour (cells beyond the window count as open)."""
    nx, ny = solid.shape
    nk = u.shape[0]
    for i in prange(nx):
        for j in range(ny):
            for k in range(nk):
                if solid[i, j] > 0.5:
                    u[k, i, j, 0] = 0.0
                    u[k, i, j, 1] = 0.0
                    continue
                if i + 1 < nx and solid[i + 1, j] > 0.5:
                    u[k, i, j, 0] = min(u[k, i, j, 0], 0.0)
                if i > 0 and solid[i - 1, j] > 0.5:
                    u[k, i, j, 0] = max(u[k, i, j, 0], 0.0)
                if j + 1 < ny and solid[i, j + 1] > 0.5:
                    u[k, i, j, 1] = min(u[k, i, j, 1], 0.0)
                if j > 0 and solid[i, j - 1] > 0.5:
                    u[k, i, j, 1] = max(u[k, i, j, 1], 0.0)


@njit(parallel=True, fastmath=True, cache=True)
def extrapolate(phi, u, u_prev):
    """In place: empty nodes (phi <= PHI_EMPTY) with fluid nodes in their 3 x 3 neighbourhood
    get those nodes' mean U and U' (each fluid node counts once)."""
    nx, ny = phi.shape
    for i in prange(nx):
        for j in range(ny):
            if phi[i, j] > PHI_EMPTY:
                continue
            c = 0
            a0 = a1 = b0 = b1 = 0.0
            for di in range(-1, 2):
                for dj in range(-1, 2):
                    a = i + di
                    b = j + dj
                    if 0 <= a < nx and 0 <= b < ny and phi[a, b] > PHI_EMPTY:
                        c += 1
                        a0 += u[a, b, 0]
                        a1 += u[a, b, 1]
                        b0 += u_prev[a, b, 0]
                        b1 += u_prev[a, b, 1]
            if c > 0:
                u[i, j, 0] = a0 / c
                u[i, j, 1] = a1 / c
                u_prev[i, j, 0] = b0 / c
                u_prev[i, j, 1] = b1 / c


class StateBuffers:
    """Flat buffers for the grid state of any window up to `max_cells` cells, allocated once;
    `views(window)` gives C-contiguous arrays of the window's shape backed by them."""

    def __init__(self, max_cells: int, n: int, substeps: int):
        self.max_cells = max_cells
        self.acc = np.zeros(max_cells * 5)
        self.phi = np.zeros(max_cells)
        self.u = np.zeros(max_cells * 2)
        self.u_prev = np.zeros(max_cells * 2)
        self.ustar = np.zeros(max_cells * substeps * 2)
        self.q = np.zeros((n, 5))
        self.scratch = make_scratch((max_cells, 1), 5)
        self.substeps = substeps

    def views(self, w: Window):
        m = w.nx * w.ny
        if m > self.max_cells:
            raise ValueError(f"window {w.shape} exceeds the {self.max_cells} cells the buffers hold")
        return (self.acc[:m * 5].reshape(w.nx, w.ny, 5), self.phi[:m].reshape(w.nx, w.ny),
                self.u[:m * 2].reshape(w.nx, w.ny, 2), self.u_prev[:m * 2].reshape(w.nx, w.ny, 2),
                self.ustar[:m * self.substeps * 2].reshape(self.substeps, w.nx, w.ny, 2))


def grid_state(x_local: np.ndarray, V: np.ndarray, V_prev: np.ndarray, dx: float, w: Window,
               buf: StateBuffers):
    """phi (nx, ny), U, U' (nx, ny, 2) of the module docstring for window-local positions
    x_local [n, 2] [length] (views into `buf`)."""
    acc, phi, u, u_prev, _ = buf.views(w)
    q = buf.q
    q[:, 0] = 1.0
    q[:, 1:3] = V
    q[:, 3:5] = V_prev
    splat_bspline(x_local, q, dx, acc, buf.scratch[:, :acc.size], 2)
    normalise_state(acc, phi, u, u_prev)
    extrapolate(phi, u, u_prev)
    return phi, u, u_prev
