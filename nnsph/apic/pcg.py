"""MIC(0)-preconditioned conjugate gradients on the projection's compact fluid-cell system
(`projection.assemble`: diag and the 4 neighbours' numbers, -1 off the fluid; A_cn = -1 for
fluid neighbours). Bridson 2015, "Fluid simulation for computer graphics", fig. 5.3-5.5
(tau = 0.97, sigma = 0.25); grid order makes the i - 1 and j - 1 neighbours come first, so the
incomplete factorisation's sweeps run over the vectors in order. The vector operations have
parallel twins, used from PARALLEL_CELLS fluid cells (here and in `multigrid.mgpcg`).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from nnsph.apic import FASTMATH

TAU, SIGMA = 0.97, 0.25
XM, XP, YM, YP = 0, 1, 2, 3  # neighbour columns of `nbr` (as `projection`)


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
