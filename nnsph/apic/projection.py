"""Pressure projection: the Poisson solve that makes the face velocities divergence-free
(Bridson 2015, "Fluid simulation for computer graphics", ch. 5).

Cell units, dx = 1. Unknown q [cells^2 / s] on FLUID cells, q = 0 in AIR (free surface,
Dirichlet), no flux through solid faces (Neumann); the update is u_f -= q_b - q_a across
every non-solid face between cells a, b with a fluid side. With div the discrete divergence
of the face velocities (fluid cells) and `target` a prescribed divergence (the volume term,
`nnsph.apic.volume`), the system is

    A q = target - div u*,  A_cc = non-solid neighbours of c,  A_cn = -1 for fluid neighbours n

(SPD when every fluid region touches air). In WCSPH units p = rho0 dx^2 q / dt. Solved with
MIC(0)-preconditioned conjugate gradients on the grid (Bridson 2015, fig. 5.3-5.5, tau = 0.97,
sigma = 0.25) to a relative residual `tol` (max norm); `scipy_matrix` assembles the same A for
scipy's direct solver (the check in tests/test_apic.py, the timing in benchmarks/apic.py).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from nnsph.apic import FASTMATH
from nnsph.apic.mac import FLUID, SOLID

TAU, SIGMA = 0.97, 0.25


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def assemble(flags, u, v, target, diag, ai, aj, b):
    """Matrix coefficients (diag, ai = A[c, c + x], aj = A[c, c + y]) and right-hand side b."""
    nx, ny = flags.shape
    for i in prange(nx):
        for j in range(ny):
            diag[i, j] = 0.0
            ai[i, j] = 0.0
            aj[i, j] = 0.0
            b[i, j] = 0.0
            if flags[i, j] != FLUID:
                continue
            d = 0.0
            if flags[i - 1, j] != SOLID:
                d += 1.0
            if flags[i + 1, j] != SOLID:
                d += 1.0
                if flags[i + 1, j] == FLUID:
                    ai[i, j] = -1.0
            if flags[i, j - 1] != SOLID:
                d += 1.0
            if flags[i, j + 1] != SOLID:
                d += 1.0
                if flags[i, j + 1] == FLUID:
                    aj[i, j] = -1.0
            diag[i, j] = d
            div = u[i + 1, j] - u[i, j] + v[i, j + 1] - v[i, j]
            b[i, j] = target[i, j] - div


@njit(fastmath=FASTMATH, cache=True)
def mic0(flags, diag, ai, aj, precon):
    nx, ny = flags.shape
    for i in range(nx):
        for j in range(ny):
            precon[i, j] = 0.0
            if flags[i, j] != FLUID:
                continue
            a = ai[i - 1, j] * precon[i - 1, j]
            c = aj[i, j - 1] * precon[i, j - 1]
            e = diag[i, j] - a * a - c * c - TAU * (ai[i - 1, j] * aj[i - 1, j] * precon[i - 1, j] ** 2
                                                   + aj[i, j - 1] * ai[i, j - 1] * precon[i, j - 1] ** 2)
            if e < SIGMA * diag[i, j]:
                e = diag[i, j]
            precon[i, j] = 1.0 / np.sqrt(e)


@njit(fastmath=FASTMATH, cache=True)
def _apply_precon(flags, ai, aj, precon, r, tmp, z):
    nx, ny = flags.shape
    for i in range(nx):
        for j in range(ny):
            if flags[i, j] == FLUID:
                t = r[i, j] - ai[i - 1, j] * precon[i - 1, j] * tmp[i - 1, j] \
                    - aj[i, j - 1] * precon[i, j - 1] * tmp[i, j - 1]
                tmp[i, j] = t * precon[i, j]
            else:
                tmp[i, j] = 0.0
    for i in range(nx - 1, -1, -1):
        for j in range(ny - 1, -1, -1):
            if flags[i, j] == FLUID:
                t = tmp[i, j] - ai[i, j] * precon[i, j] * z[i + 1, j] - aj[i, j] * precon[i, j] * z[i, j + 1]
                z[i, j] = t * precon[i, j]
            else:
                z[i, j] = 0.0


@njit(fastmath=FASTMATH, cache=True)
def _apply_A(flags, diag, ai, aj, s, out):
    nx, ny = flags.shape
    for i in range(nx):
        for j in range(ny):
            if flags[i, j] == FLUID:
                out[i, j] = diag[i, j] * s[i, j] + ai[i, j] * s[i + 1, j] + ai[i - 1, j] * s[i - 1, j] \
                    + aj[i, j] * s[i, j + 1] + aj[i, j - 1] * s[i, j - 1]
            else:
                out[i, j] = 0.0


@njit(fastmath=FASTMATH, cache=True)
def _dot(flags, a, b):
    nx, ny = flags.shape
    s = 0.0
    for i in range(nx):
        for j in range(ny):
            if flags[i, j] == FLUID:
                s += a[i, j] * b[i, j]
    return s


@njit(fastmath=FASTMATH, cache=True)
def pcg(flags, diag, ai, aj, b, q, precon, r, z, s, tmp, tol, max_iter):
    """MIC(0)-PCG for A q = b (q starts at 0); returns (iterations, max |residual| / max |b|),
    iterations = -1 when it did not converge within max_iter."""
    nx, ny = flags.shape
    mic0(flags, diag, ai, aj, precon)
    bmax = 0.0
    for i in range(nx):
        for j in range(ny):
            q[i, j] = 0.0
            r[i, j] = b[i, j]
            bmax = max(bmax, abs(b[i, j]))
    if not bmax > 0.0:
        return 0, 0.0 if bmax == 0.0 else bmax
    _apply_precon(flags, ai, aj, precon, r, tmp, z)
    for i in range(nx):
        for j in range(ny):
            s[i, j] = z[i, j]
    sigma = _dot(flags, z, r)
    for it in range(1, max_iter + 1):
        _apply_A(flags, diag, ai, aj, s, z)
        alpha = sigma / _dot(flags, z, s)
        rmax = 0.0
        for i in range(nx):
            for j in range(ny):
                q[i, j] += alpha * s[i, j]
                r[i, j] -= alpha * z[i, j]
                rmax = max(rmax, abs(r[i, j]))
        if rmax <= tol * bmax or not rmax == rmax:
            return it, rmax / bmax
        _apply_precon(flags, ai, aj, precon, r, tmp, z)
        sigma_new = _dot(flags, z, r)
        beta = sigma_new / sigma
        sigma = sigma_new
        for i in range(nx):
            for j in range(ny):
                s[i, j] = z[i, j] + beta * s[i, j]
    return -1, rmax / bmax


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def subtract_gradient(flags, q, u, v):
    """u_f -= q_b - q_a on non-solid faces with a fluid side (q = 0 off fluid cells)."""
    nx, ny = flags.shape
    for i in prange(1, nx):
        for j in range(ny):
            a = flags[i - 1, j]
            c = flags[i, j]
            if a != SOLID and c != SOLID and (a == FLUID or c == FLUID):
                u[i, j] -= (q[i, j] if c == FLUID else 0.0) - (q[i - 1, j] if a == FLUID else 0.0)
    for i in prange(nx):
        for j in range(1, ny):
            a = flags[i, j - 1]
            c = flags[i, j]
            if a != SOLID and c != SOLID and (a == FLUID or c == FLUID):
                v[i, j] -= (q[i, j] if c == FLUID else 0.0) - (q[i, j - 1] if a == FLUID else 0.0)


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def divergence(flags, u, v, out):
    """Discrete divergence of the face velocities on fluid cells (0 elsewhere)."""
    nx, ny = flags.shape
    for i in prange(nx):
        for j in range(ny):
            out[i, j] = u[i + 1, j] - u[i, j] + v[i, j + 1] - v[i, j] if flags[i, j] == FLUID else 0.0


def scipy_matrix(flags: np.ndarray, diag: np.ndarray, ai: np.ndarray, aj: np.ndarray):
    """(A as scipy CSR over the fluid cells, their (i, j) indices) from `assemble`'s output."""
    import scipy.sparse as sp

    ii, jj = np.nonzero(flags == FLUID)
    index = -np.ones(flags.shape, np.int64)
    index[ii, jj] = np.arange(len(ii))
    rows, cols, vals = [np.arange(len(ii))], [np.arange(len(ii))], [diag[ii, jj]]
    for di, dj, coef in ((1, 0, ai), (0, 1, aj)):
        k = index[ii + di, jj + dj]
        sel = (k >= 0) & (coef[ii, jj] != 0)
        for r, c in ((index[ii, jj][sel], k[sel]), (k[sel], index[ii, jj][sel])):
            rows.append(r)
            cols.append(c)
            vals.append(coef[ii, jj][sel])
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(len(ii),) * 2)
    return A, (ii, jj)
