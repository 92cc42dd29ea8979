"""Explicit grid viscosity with WCSPH's own kinematic viscosity.

nu = alpha h c0 / 8 (Monaghan 2005, Rep. Prog. Phys. 68, 1703: the shear viscosity of the
artificial viscosity in 2D; `nnsph.grid.viscosity.monaghan_kinematic_viscosity`), about
2.5 cells^2 / s on the thesis dam break. Per face grid, forward Euler of du/dt = nu lap u with
the 5-point Laplacian over the face's neighbours with a velocity (an empty face adds no flux:
a stress-free surface; a face inside a wall is a ghost at rest for a no-slip scene, else
adds no flux). Stable for nu dt / dx^2 <= 1/4; a longer step is split into that many explicit
sub-steps (`substeps`), so no implicit solve is needed at the frame's time scale
(nu dt = 0.083 cells^2 at 30 fps).
"""

from __future__ import annotations

import math

from numba import njit, prange

from nnsph.apic import FASTMATH
from nnsph.apic.mac import INSIDE, NONE, OWN

STABLE = 0.25  # nu dt / dx^2 bound of the explicit 2D 5-point scheme


def substeps(nu_cells: float, dt: float) -> int:
    """Explicit sub-steps that keep nu dt / dx^2 per sub-step <= STABLE (nu in cells^2 / s)."""
    return max(1, math.ceil(nu_cells * dt / STABLE - 1e-12))


@njit(inline="always", fastmath=FASTMATH, cache=True)
def _flux(u, valid, a, b, uf, no_slip):
    state = valid[a, b]
    if state == NONE:
        return 0.0
    if state == INSIDE:
        return -uf if no_slip else 0.0  # a ghost at rest inside the wall, or no stress
    return u[a, b] - uf


WET = 0.8  # particle volume fraction from which a wall's no-slip acts: 2 layers of particles


@njit(inline="always", fastmath=FASTMATH, cache=True)
def _wet(phi, axis, i, j):
    """Whether face (i, j) of the `axis` grid touches a cell at least WET full."""
    nx, ny = phi.shape
    if axis == 0:
        return (i > 0 and phi[i - 1, j] >= WET) or (i < nx and phi[i, j] >= WET)
    return (j > 0 and phi[i, j - 1] >= WET) or (j < ny and phi[i, j] >= WET)


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def _diffuse(u, valid, phi, axis, k, no_slip, out):
    n0, n1 = u.shape
    for i in prange(n0):
        for j in range(n1):
            uf = u[i, j]
            if valid[i, j] != OWN:
                out[i, j] = uf
                continue
            ns = no_slip and _wet(phi, axis, i, j)
            s = 0.0
            if i > 0:
                s += _flux(u, valid, i - 1, j, uf, ns)
            if i < n0 - 1:
                s += _flux(u, valid, i + 1, j, uf, ns)
            if j > 0:
                s += _flux(u, valid, i, j - 1, uf, ns)
            if j < n1 - 1:
                s += _flux(u, valid, i, j + 1, uf, ns)
            out[i, j] = uf + k * s


def apply(u, valid, phi, axis: int, nu_cells: float, dt: float, no_slip: bool, tmp) -> None:
    """u += dt nu lap u on the faces with a velocity of their own (OWN), in place; `no_slip`:
    a tangential face inside a wall is a ghost at rest for a face touching a cell at least WET
    full (phi: the particles' volume fractions, without the solids' share: a fluid beside a
    wall reads 7/8, one line of particles on it at most 3/4; the scene's physics.boundary, as
    WCSPH's viscosity against its wall particles), else it adds no stress: a line of lone
    particles on a wall slides freely, where a ghost at rest gave it a terminal speed of
    g / (nu / dx^2) = 4 cells / s (the line crawled down the wall for seconds)."""
    if nu_cells <= 0.0:
        return
    n = substeps(nu_cells, dt)
    k = nu_cells * dt / n
    for _ in range(n):
        _diffuse(u, valid, phi, axis, k, no_slip, tmp)
        u[...] = tmp
