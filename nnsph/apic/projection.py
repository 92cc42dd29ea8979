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

TAU, SIGMA = 0.97, 0.25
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
def mic0(m, nbr, diag, precon):
    for k in range(m):
        e = diag[k]
        a = nbr[k, XM]
        c = nbr[k, YM]
        if a >= 0:
            pa = precon[a]
            e -= pa * pa * (1.0 + TAU * (nbr[a, YP] >= 0))  # (A_a,k pa)^2 + tau A_a,k A_a,a+y pa^2
        if c >= 0:
            pc = precon[c]
            e -= pc * pc * (1.0 + TAU * (nbr[c, XP] >= 0))
        if e < SIGMA * diag[k]:
            e = diag[k]
        precon[k] = 1.0 / np.sqrt(e)


@njit(fastmath=FASTMATH, cache=True)
def _apply_precon(m, nbr, precon, r, tmp, z):
    for k in range(m):
        t = r[k]
        a = nbr[k, XM]
        c = nbr[k, YM]
        if a >= 0:
            t += precon[a] * tmp[a]
        if c >= 0:
            t += precon[c] * tmp[c]
        tmp[k] = t * precon[k]
    for k in range(m - 1, -1, -1):
        t = tmp[k]
        a = nbr[k, XP]
        c = nbr[k, YP]
        pk = precon[k]
        if a >= 0:
            t += pk * z[a]
        if c >= 0:
            t += pk * z[c]
        z[k] = t * pk


@njit(fastmath=FASTMATH, cache=True)
def apply_A(m, nbr, diag, s, out):
    for k in range(m):
        t = diag[k] * s[k]
        for c in range(4):
            n = nbr[k, c]
            if n >= 0:
                t -= s[n]
        out[k] = t


PARALLEL_CELLS = 4096  # from this many fluid cells the vector operations run on all threads


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def _apply_A_par(m, nbr, diag, s, out):
    for k in prange(m):
        t = diag[k] * s[k]
        for c in range(4):
            n = nbr[k, c]
            if n >= 0:
                t -= s[n]
        out[k] = t


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def _dot_par(m, a, b):
    s = 0.0
    for k in prange(m):
        s += a[k] * b[k]
    return s


@njit(fastmath=FASTMATH, cache=True)
def _dot(m, a, b):
    s = 0.0
    for k in range(m):
        s += a[k] * b[k]
    return s


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def _update_par(m, q, r, s, z, alpha):
    rmax = 0.0
    for k in prange(m):
        q[k] += alpha * s[k]
        r[k] -= alpha * z[k]
        rmax = max(rmax, abs(r[k]))
    return rmax


@njit(fastmath=FASTMATH, cache=True)
def _update(m, q, r, s, z, alpha):
    rmax = 0.0
    for k in range(m):
        q[k] += alpha * s[k]
        r[k] -= alpha * z[k]
        rmax = max(rmax, abs(r[k]))
    return rmax


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def _search_par(m, s, z, beta):
    for k in prange(m):
        s[k] = z[k] + beta * s[k]


@njit(fastmath=FASTMATH, cache=True)
def pcg(m, nbr, diag, b, q, precon, r, z, s, tmp, tol, max_iter, warm=False):
    """MIC(0)-PCG for A q = b from q = 0, or from the q given (`warm`); returns (iterations,
    max |residual| / max |b|), iterations = -1 when it did not converge within max_iter.
    The preconditioner's sweeps are sequential; from PARALLEL_CELLS fluid cells the products,
    dot products and updates run on all threads."""
    par = m >= PARALLEL_CELLS
    mic0(m, nbr, diag, precon)
    bmax = 0.0
    for k in range(m):
        bmax = max(bmax, abs(b[k]))
    if not warm:
        for k in range(m):
            q[k] = 0.0
            r[k] = b[k]
    else:
        apply_A(m, nbr, diag, q, r)
        for k in range(m):
            r[k] = b[k] - r[k]
    if not bmax > 0.0:
        for k in range(m):
            q[k] = 0.0
        return 0, 0.0 if bmax == 0.0 else bmax
    rmax = 0.0
    for k in range(m):
        rmax = max(rmax, abs(r[k]))
    if rmax <= tol * bmax:
        return 0, rmax / bmax
    _apply_precon(m, nbr, precon, r, tmp, z)
    for k in range(m):
        s[k] = z[k]
    sigma = _dot(m, z, r)
    for it in range(1, max_iter + 1):
        if par:
            _apply_A_par(m, nbr, diag, s, z)
            alpha = sigma / _dot_par(m, z, s)
            rmax = _update_par(m, q, r, s, z, alpha)
        else:
            apply_A(m, nbr, diag, s, z)
            alpha = sigma / _dot(m, z, s)
            rmax = _update(m, q, r, s, z, alpha)
        if rmax <= tol * bmax or not rmax == rmax:
            return it, rmax / bmax
        _apply_precon(m, nbr, precon, r, tmp, z)
        sigma_new = _dot_par(m, z, r) if par else _dot(m, z, r)
        beta = sigma_new / sigma
        sigma = sigma_new
        if par:
            _search_par(m, s, z, beta)
        else:
            for k in range(m):
                s[k] = z[k] + beta * s[k]
    return -1, rmax / bmax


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
