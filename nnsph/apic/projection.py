"""Pressure projection: the Poisson solve that makes the face velocities divergence-free (Bridson
2015, "Fluid simulation for computer graphics", ch. 5).

Cell units, dx = 1. Unknown q [cells^2 / s] on FLUID cells, q = 0 at the free surface (AIR,
Dirichlet), no flux through solid faces (Neumann); the update is u_f -= q_b - q_a across every
non-solid face between cells a, b with a fluid side. With div the discrete divergence of the
face velocities and `target` a prescribed divergence (the volume term, `nnsph.apic.volume`), the
system on the fluid cells is

    A q = target - div u*,  A_cc = non-solid neighbours of c,  A_cn = -1 for fluid neighbours n

(SPD when every fluid region touches air), with the ghost-fluid surface (`theta`: q = 0 where
the volume fraction crosses 1/2, not at the air cell's centre; an air neighbour adds 1 / theta
to the diagonal and the same jump to the face update). In WCSPH units p = rho0 dx^2 q / dt. The
fluid cells are numbered in grid order (i, then j) into compact vectors with their 4 neighbours'
numbers (-1: not fluid), so a solve costs the fluid, not the tank. Solved with
MIC(0)-preconditioned conjugate gradients (Bridson 2015, fig. 5.3-5.5, tau = 0.97, sigma = 0.25;
grid order makes the i - 1 and j - 1 neighbours come first) to a relative residual `tol` (max
norm), started from the previous sub-step's q scaled to the new step (the pressure changes
little between sub-steps: fewer iterations); `scipy_matrix` gives the same A to scipy (the
agreement test in tests/test_apic.py, the solver timings in benchmarks/apic.py).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from nnsph.apic import FASTMATH
from nnsph.apic.mac import FLUID, SOLID
from nnsph.apic.pcg import pcg  # noqa: F401 - the solver of this system, re-exported for callers

SURFACE, THETA_MIN = 0.5, 0.2  # the free surface: volume fraction 1/2; nearest it may be, in cells


@njit(inline="always", fastmath=FASTMATH, cache=True)
def theta(pc, pa):
    """Ghost fluid (Gibou et al. 2002; Enright et al. 2003): the fraction of the way from a fluid
    cell's centre (volume fraction pc) to its air neighbour's (pa) where the fraction crosses
    SURFACE, in [THETA_MIN, 1]; q = 0 there instead of at the air cell's centre. A flat pool's
    top cell reads 7/8 against 1/8: theta = 1/2, the surface exactly half a cell up."""
    if pc - pa <= 1e-12:
        return 1.0
    return min(max((pc - SURFACE) / (pc - pa), THETA_MIN), 1.0)
XM, XP, YM, YP = 0, 1, 2, 3  # neighbour columns of `nbr`


@njit(fastmath=FASTMATH, cache=True)
def assemble(flags, phi, u, v, target, index, cells, nbr, diag, b):
    """Number the fluid cells (index [nx, ny], -1 elsewhere; cells [m, 2]), their neighbours
    nbr [m, 4], the diagonal (an air neighbour adds 1 / theta, `theta` of the volume
    fractions phi) and the right-hand side b; returns m."""
    nx, ny = flags.shape
    m = 0
    for i in range(nx):
        for j in range(ny):
            if flags[i, j] == FLUID:
                index[i, j] = m
                cells[m, 0] = i
                cells[m, 1] = j
                m += 1
            else:
                index[i, j] = -1
    for k in range(m):
        i = cells[k, 0]
        j = cells[k, 1]
        d = 0.0
        for c, a, bb in ((XM, i - 1, j), (XP, i + 1, j), (YM, i, j - 1), (YP, i, j + 1)):
            f = flags[a, bb]
            if f == FLUID:
                d += 1.0
            elif f != SOLID:
                d += 1.0 / theta(phi[i, j], phi[a, bb])
            nbr[k, c] = index[a, bb]
        diag[k] = d
        b[k] = target[i, j] - (u[i + 1, j] - u[i, j] + v[i, j + 1] - v[i, j])
    return m


@njit(fastmath=FASTMATH, cache=True)
def from_grid(m, cells, grid, scale, q):
    """q = scale * grid at the fluid cells: the previous sub-step's solution as the initial
    guess (q scales with the step, q = p dt / (rho0 dx^2): scale = dt / dt_previous)."""
    for k in range(m):
        q[k] = scale * grid[cells[k, 0], cells[k, 1]]


@njit(fastmath=FASTMATH, cache=True)
def to_grid(m, cells, q, grid):
    """grid = q on the fluid cells, 0 elsewhere."""
    grid[:] = 0.0
    for k in range(m):
        grid[cells[k, 0], cells[k, 1]] = q[k]


@njit(inline="always", fastmath=FASTMATH, cache=True)
def _jump(fa, fb, qa, qb, pa, pb):
    """q_b - q_a across a face between cells a and b (one of them fluid), ghost fluid on air."""
    if fa == FLUID and fb == FLUID:
        return qb - qa
    if fa == FLUID:
        return -qa / theta(pa, pb)
    return qb / theta(pb, pa)


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def subtract_gradient(flags, phi, q, u, v):
    """u_f -= q_b - q_a on non-solid faces with a fluid side (q grid: 0 off fluid cells; the
    ghost-fluid value across an air face, as `assemble`)."""
    nx, ny = flags.shape
    for i in prange(1, nx):
        for j in range(ny):
            a = flags[i - 1, j]
            c = flags[i, j]
            if a != SOLID and c != SOLID and (a == FLUID or c == FLUID):
                u[i, j] -= _jump(a, c, q[i - 1, j], q[i, j], phi[i - 1, j], phi[i, j])
    for i in prange(nx):
        for j in range(1, ny):
            a = flags[i, j - 1]
            c = flags[i, j]
            if a != SOLID and c != SOLID and (a == FLUID or c == FLUID):
                v[i, j] -= _jump(a, c, q[i, j - 1], q[i, j], phi[i, j - 1], phi[i, j])


@njit(fastmath=FASTMATH, cache=True)
def pressure_field(flags, phi, q, out):
    """q extended for interpolation at the particles: fluid cells q, an air cell beside fluid
    the mean of its ghost values q_c (1 - 1 / theta) (0 at the surface), a solid cell the mean
    of its fluid neighbours (no flux), other cells 0."""
    nx, ny = flags.shape
    for i in range(nx):
        for j in range(ny):
            f = flags[i, j]
            if f == FLUID:
                out[i, j] = q[i, j]
                continue
            s = 0.0
            c = 0
            for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)):
                if 0 <= a < nx and 0 <= b < ny and flags[a, b] == FLUID:
                    s += q[a, b] if f == SOLID else q[a, b] * (1.0 - 1.0 / theta(phi[a, b], phi[i, j]))
                    c += 1
            out[i, j] = s / c if c > 0 else 0.0


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def divergence(flags, u, v, out):
    """Discrete divergence of the face velocities on fluid cells (0 elsewhere)."""
    nx, ny = flags.shape
    for i in prange(nx):
        for j in range(ny):
            out[i, j] = u[i + 1, j] - u[i, j] + v[i, j + 1] - v[i, j] if flags[i, j] == FLUID else 0.0


def scipy_matrix(m: int, nbr: np.ndarray, diag: np.ndarray):
    """A of `assemble` (m fluid cells) as a scipy CSR matrix."""
    import scipy.sparse as sp

    rows, cols = np.nonzero(nbr[:m] >= 0)
    A = sp.csr_matrix((np.full(len(rows), -1.0), (rows, nbr[:m][rows, cols])), shape=(m, m))
    return (A + sp.diags(diag[:m])).tocsr()
