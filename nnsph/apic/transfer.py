"""Particle <-> grid transfers on the MAC grid: APIC (Jiang et al. 2015, "The affine
particle-in-cell method", SIGGRAPH), FLIP (Brackbill & Ruppel 1986; Zhu & Bridson 2005, blended
with PIC by a ratio) and PIC, all with quadratic B-splines, one transfer per face grid.

Cell units throughout (positions in cells, velocities in cells / s). For component a (0: u on
vertical faces at offset (0, 1/2), 1: v on horizontal faces at (1/2, 0)) and particle p with
velocity v_p and affine vector c_p^a (row a of the APIC matrix C_p):

    P2G   m_f = sum_p w_fp,   m_f u_f = sum_p w_fp (v_p^a + c_p^a . (x_f - x_p))
    G2P   v_p^a = sum_f w_fp u_f,   c_p^a = D^-1 sum_f w_fp u_f (x_f - x_p),   D = 1/4 (cells^2)

(D = dx^2 / 4 for quadratic B-splines, Jiang et al. eq. 10). PIC is APIC with C = 0; FLIP
keeps v_p + sum_f w_fp (u_f - u_f^old) with weight `flip_ratio` and the PIC velocity with the
rest. The scatter is race-free without atomics: each thread splats its own block of particles
into a private grid, and the private grids are summed (`reduce`).
"""

from __future__ import annotations

import math

from numba import njit, prange

from nnsph.apic import FASTMATH

APIC, FLIP, PIC = 0, 1, 2
TRANSFERS = {"apic": APIC, "flip": FLIP, "pic": PIC}


@njit(inline="always", fastmath=FASTMATH, cache=True)
def weights(s, n):
    """Quadratic B-spline on nodes 0 .. n - 1 at coordinate s (node units): first node b (kept
    in [0, n - 3]), the three weights, and f = s - b (node k sits at offset k - f)."""
    b = int(math.floor(s - 0.5))
    b = min(max(b, 0), n - 3)
    f = s - b
    a = 1.5 - f
    c = f - 1.0
    d = f - 0.5
    return b, 0.5 * a * a, 0.75 - c * c, 0.5 * d * d, f


@njit(inline="always", fastmath=FASTMATH, cache=True)
def pick(k, w0, w1, w2):
    if k == 0:
        return w0
    if k == 1:
        return w1
    return w2


@njit(fastmath=FASTMATH, cache=True)
def _splat(X, V, C, lo, hi, a, ox, oy, mass, mom):
    n0, n1 = mass.shape
    for p in range(lo, hi):
        bx, x0, x1, x2, fx = weights(X[p, 0] - ox, n0)
        by, y0, y1, y2, fy = weights(X[p, 1] - oy, n1)
        va = V[p, a]
        cx = C[p, a, 0]
        cy = C[p, a, 1]
        for ki in range(3):
            wx = pick(ki, x0, x1, x2)
            dxp = ki - fx
            for kj in range(3):
                w = wx * pick(kj, y0, y1, y2)
                mass[bx + ki, by + kj] += w
                mom[bx + ki, by + kj] += w * (va + cx * dxp + cy * (kj - fy))


@njit(fastmath=FASTMATH, cache=True)
def _splat_weights(X, lo, hi, phi):
    n0, n1 = phi.shape
    for p in range(lo, hi):
        bx, x0, x1, x2, fx = weights(X[p, 0] - 0.5, n0)
        by, y0, y1, y2, fy = weights(X[p, 1] - 0.5, n1)
        for ki in range(3):
            wx = pick(ki, x0, x1, x2)
            for kj in range(3):
                phi[bx + ki, by + kj] += wx * pick(kj, y0, y1, y2)


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def p2g(X, V, C, um, up, vm, vp, phi, pum, pup, pvm, pvp, pphi, nt):
    """Mass and momentum of both face grids and the cell-centre volume fraction phi (sum of
    weights: 1 per cell for a rest lattice), through nt private grids pum.. [>= nt, ...] (nt:
    `numba.get_num_threads()`, passed in: reading it here would stop Numba caching the function)."""
    n = X.shape[0]
    nt = max(1, min(nt, pum.shape[0]))
    chunk = (n + nt - 1) // nt
    for t in prange(nt):
        pum[t].fill(0.0)
        pup[t].fill(0.0)
        pvm[t].fill(0.0)
        pvp[t].fill(0.0)
        pphi[t].fill(0.0)
        lo = t * chunk
        hi = min(n, lo + chunk)
        _splat(X, V, C, lo, hi, 0, 0.0, 0.5, pum[t], pup[t])
        _splat(X, V, C, lo, hi, 1, 0.5, 0.0, pvm[t], pvp[t])
        _splat_weights(X, lo, hi, pphi[t])
    reduce(pum, nt, um)
    reduce(pup, nt, up)
    reduce(pvm, nt, vm)
    reduce(pvp, nt, vp)
    reduce(pphi, nt, phi)


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def splat_weights(X, phi, pphi, nt):
    """phi = cell-centre volume fraction of the particles X (private grids pphi)."""
    n = X.shape[0]
    nt = max(1, min(nt, pphi.shape[0]))
    chunk = (n + nt - 1) // nt
    for t in prange(nt):
        pphi[t].fill(0.0)
        lo = t * chunk
        _splat_weights(X, lo, min(n, lo + chunk), pphi[t])
    reduce(pphi, nt, phi)


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def reduce(priv, nt, out):
    n0, n1 = out.shape
    for i in prange(n0):
        for j in range(n1):
            s = 0.0
            for t in range(nt):
                s += priv[t, i, j]
            out[i, j] = s


@njit(inline="always", fastmath=FASTMATH, cache=True)
def _gather(u, u_old, px, py, ox, oy):
    """(sum w u, sum w (u - u_old), D^-1 sum w u dx, D^-1 sum w u dy) at (px, py)."""
    n0, n1 = u.shape
    bx, x0, x1, x2, fx = weights(px - ox, n0)
    by, y0, y1, y2, fy = weights(py - oy, n1)
    s = 0.0
    d = 0.0
    cx = 0.0
    cy = 0.0
    for ki in range(3):
        wx = pick(ki, x0, x1, x2)
        for kj in range(3):
            w = wx * pick(kj, y0, y1, y2)
            uf = u[bx + ki, by + kj]
            wu = w * uf
            s += wu
            d += w * (uf - u_old[bx + ki, by + kj])
            cx += wu * (ki - fx)
            cy += wu * (kj - fy)
    return s, d, 4.0 * cx, 4.0 * cy


@njit(inline="always", fastmath=FASTMATH, cache=True)
def linear(u, px, py, ox, oy):
    """Bilinear interpolation of the face grid u (node offset (ox, oy)) at (px, py)."""
    n0, n1 = u.shape
    sx = min(max(px - ox, 0.0), n0 - 1.0)
    sy = min(max(py - oy, 0.0), n1 - 1.0)
    i = min(int(sx), n0 - 2)
    j = min(int(sy), n1 - 2)
    fx = sx - i
    fy = sy - j
    return ((1.0 - fx) * ((1.0 - fy) * u[i, j] + fy * u[i, j + 1])
            + fx * ((1.0 - fy) * u[i + 1, j] + fy * u[i + 1, j + 1]))


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def g2p(X, V, C, Vg, u, v, u_old, v_old, mode, flip_ratio):
    """Grid -> particles: V and C by the transfer `mode` (APIC, FLIP with `flip_ratio`, PIC);
    Vg = the bilinearly interpolated grid velocity, what moves the particle: it falls to 0
    linearly at a solid face, so no particle crosses a wall in a step of less than a cell
    (the quadratic B-spline's velocity does not vanish there: a particle on the wall still
    gets 1/8 of the next face's inflow)."""
    for p in prange(X.shape[0]):
        px = X[p, 0]
        py = X[p, 1]
        su, du, cux, cuy = _gather(u, u_old, px, py, 0.0, 0.5)
        sv, dv, cvx, cvy = _gather(v, v_old, px, py, 0.5, 0.0)
        Vg[p, 0] = linear(u, px, py, 0.0, 0.5)
        Vg[p, 1] = linear(v, px, py, 0.5, 0.0)
        if mode == FLIP:
            V[p, 0] = flip_ratio * (V[p, 0] + du) + (1.0 - flip_ratio) * su
            V[p, 1] = flip_ratio * (V[p, 1] + dv) + (1.0 - flip_ratio) * sv
        else:
            V[p, 0] = su
            V[p, 1] = sv
        if mode == APIC:
            C[p, 0, 0] = cux
            C[p, 0, 1] = cuy
            C[p, 1, 0] = cvx
            C[p, 1, 1] = cvy


@njit(parallel=True, fastmath=FASTMATH, cache=True)
def interp_cells(g, X, out):
    """out_p = quadratic B-spline interpolation of the cell-centred field g at X."""
    n0, n1 = g.shape
    for p in prange(X.shape[0]):
        bx, x0, x1, x2, fx = weights(X[p, 0] - 0.5, n0)
        by, y0, y1, y2, fy = weights(X[p, 1] - 0.5, n1)
        s = 0.0
        for ki in range(3):
            wx = pick(ki, x0, x1, x2)
            for kj in range(3):
                s += wx * pick(kj, y0, y1, y2) * g[bx + ki, by + kj]
        out[p] = s
