"""Partition-of-unity particle <-> grid transfers with tensor-product B-splines.

The thesis splats particles with the SPH kernel (4.1.1), whose cell weights do not sum to a
constant: a perfect one-particle-per-cell lattice gives a grid density that depends on the
lattice's offset to the cells (thesis 6.1, Figure 6.1). B-spline weights, as in PIC/MPM
(Steffen, Kirby & Berzins 2008, "Analysis and reduction of quadrature errors in the material
point method", eqs. 6-8; Jiang et al. 2016, "The material point method for simulating
continuum materials", SIGGRAPH course notes, section 8.1, eqs. 121-123), form a partition of
unity, sum_c N(x_c - x) = 1 for every x, and reproduce linear fields; so a uniform lattice
gives a uniform grid at any offset, the mass is conserved exactly, and interpolating a
uniform grid back gives the same value at every particle.

Nodes are the cell centres x_c = ((i + 0.5) dx, (j + 0.5) dx) (CONTRIBUTING_NOTES). With
u = x / dx - 0.5 the node coordinate of a position, the 1D weights are (d = |u - i| in cells):

    quadratic (order 2, 3 nodes): N(d) = 3/4 - d^2 (d < 1/2), (3/2 - d)^2 / 2 (d < 3/2), else 0
    cubic     (order 3, 4 nodes): N(d) = d^3/2 - d^2 + 2/3 (d < 1), (2 - d)^3 / 6 (d < 2), else 0

and the 2D weight is w_c(x) = N(u - i) N(v - j) (dimensionless, sums to 1). Nodes outside the
grid are dropped (their weight is lost); a particle keeps all its weight when it lies at least
1.5 cells (quadratic) / 2 cells (cubic) from the grid's outer edge, e.g. every fluid particle
of a scene with 1-cell walls for the quadratic spline.

    splat:        out[c] = sum_j w_c(x_j) q_j          (`splat_bspline`)
    interpolate:  out[p] = sum_c w_c(x_p) g[c]         (`interp_bspline`, the exact transpose)
    density grid: rho_c  = sum_j m_j w_c(x_j) / dx^2   (the splat of m_j / dx^2) [mass / length^2]

Rest density: a lattice of spacing dx with mass m per particle gives exactly m / dx^2. The
WCSPH particle mass is calibrated to rho0 / S (S = 1.0008 / h^2, `nnsph.sph.boundary.
particle_mass`) so that the SPH sum of a rest lattice is rho0; on the B-spline grid that same
lattice reads m / dx^2 = 0.99914 rho0, which is the rest density an equation of state on this
grid has to use.

Limits: partition of unity makes a *complete* lattice offset-invariant; an isolated cluster
(e.g. the bare 4-particle square of Figure 6.1) still depends mildly on its offset (particle
density 0.610 vs 0.5625 m / dx^2 for the quadratic spline, against 0.7 vs 0.521 for the
kernel), because grid-then-back is the kernel K(x_p, x_j) = sum_c w_c(x_p) w_c(x_j), which
is not translation invariant.

Arrays: positions x [n, 2] float64; per-particle q [n] or [n, k]; grids (nx, ny) or
(nx, ny, k), float64, C-contiguous. Scratch of the scatter: float64 [nchunks, >= nx * ny * k],
one private grid per chunk of particles (no atomics on CPU); nchunks = numba.get_num_threads()
is best, and the result does not depend on it beyond round-off.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

from nnsph.grid.transfer import sum_private

ORDERS = (2, 3)  # quadratic, cubic


@njit(inline="always", fastmath=True, cache=True)
def weights_1d(u, order):
    """First node index and the (order + 1) weights of node coordinate u (w3 = 0 for order 2)."""
    if order == 2:
        base = int(math.floor(u + 0.5)) - 1
        f = u - base  # in [0.5, 1.5)
        a = 1.5 - f
        b = f - 1.0
        c = f - 0.5
        return base, 0.5 * a * a, 0.75 - b * b, 0.5 * c * c, 0.0
    base = int(math.floor(u)) - 1
    f = u - base  # in [1, 2)
    d1 = f - 1.0  # distance to node base + 1, in [0, 1)
    d2 = 2.0 - f  # distance to node base + 2, in (0, 1]
    e0 = 2.0 - f
    return (base, e0 * e0 * e0 / 6.0, 0.5 * d1 * d1 * d1 - d1 * d1 + 2.0 / 3.0,
            0.5 * d2 * d2 * d2 - d2 * d2 + 2.0 / 3.0, d1 * d1 * d1 / 6.0)


@njit(inline="always", fastmath=True, cache=True)
def _pick(k, w0, w1, w2, w3):
    if k == 0:
        return w0
    if k == 1:
        return w1
    if k == 2:
        return w2
    return w3


@njit(inline="always", fastmath=True, cache=True)
def _clamp_base(base, n, order):
    """Keep a (possibly garbage, e.g. NaN-derived) first node inside [-order - 1, n]: nodes
    outside the grid are skipped anyway, this only keeps the loop bounds sane."""
    return min(max(base, -order - 1), n)


@njit(parallel=True, fastmath=True, cache=True)
def splat_bspline(x, q, dx, out, scratch, order=2):
    """Particle -> grid: out (nx, ny[, k]) = sum_j w_c(x_j) q_j with B-spline weights of `order`
    (2 quadratic, 3 cubic). x [n, 2] [length], q [n] or [n, k], dx cell size [length];
    scratch [nchunks, >= nx * ny * k]. Units of out = units of q (weights are dimensionless)."""
    nx, ny = out.shape[0], out.shape[1]
    n = x.shape[0]
    q2 = q.reshape((n, -1))
    nk = q2.shape[1]
    m = nx * ny * nk
    nchunks = scratch.shape[0]
    npts = order + 1
    inv = 1.0 / dx
    for t in prange(nchunks):
        buf = scratch[t]
        for c in range(m):
            buf[c] = 0.0
        for p in range(t * n // nchunks, (t + 1) * n // nchunks):
            bi, a0, a1, a2, a3 = weights_1d(x[p, 0] * inv - 0.5, order)
            bj, b0, b1, b2, b3 = weights_1d(x[p, 1] * inv - 0.5, order)
            bi = _clamp_base(bi, nx, order)
            bj = _clamp_base(bj, ny, order)
            if nk == 1 and bi >= 0 and bi + npts <= nx and bj >= 0 and bj + npts <= ny:
                qp = q2[p, 0]  # the usual case: the whole window inside, no tests per node
                for a in range(npts):
                    wa = _pick(a, a0, a1, a2, a3) * qp
                    row = (bi + a) * ny + bj
                    for b in range(npts):
                        buf[row + b] += wa * _pick(b, b0, b1, b2, b3)
                continue
            for a in range(npts):
                i = bi + a
                if i < 0 or i >= nx:
                    continue
                wa = _pick(a, a0, a1, a2, a3)
                for b in range(npts):
                    j = bj + b
                    if j < 0 or j >= ny:
                        continue
                    w = wa * _pick(b, b0, b1, b2, b3)
                    base = (i * ny + j) * nk
                    for k in range(nk):
                        buf[base + k] += w * q2[p, k]
    sum_private(scratch, out.reshape(m))


@njit(parallel=True, fastmath=True, cache=True)
def interp_bspline(g, dx, x, out, order=2):
    """Grid -> particle: out [n] or [n, k] = sum_c w_c(x_p) g[c], g (nx, ny[, k]); the exact
    transpose of `splat_bspline` (same weights, nodes outside the grid dropped)."""
    nx, ny = g.shape[0], g.shape[1]
    n = x.shape[0]
    g3 = g.reshape((nx, ny, -1))
    o2 = out.reshape((n, -1))
    nk = g3.shape[2]
    npts = order + 1
    inv = 1.0 / dx
    for p in prange(n):
        bi, a0, a1, a2, a3 = weights_1d(x[p, 0] * inv - 0.5, order)
        bj, b0, b1, b2, b3 = weights_1d(x[p, 1] * inv - 0.5, order)
        bi = _clamp_base(bi, nx, order)
        bj = _clamp_base(bj, ny, order)
        for k in range(nk):
            o2[p, k] = 0.0
        for a in range(npts):
            i = bi + a
            if i < 0 or i >= nx:
                continue
            wa = _pick(a, a0, a1, a2, a3)
            for b in range(npts):
                j = bj + b
                if j < 0 or j >= ny:
                    continue
                w = wa * _pick(b, b0, b1, b2, b3)
                for k in range(nk):
                    o2[p, k] += w * g3[i, j, k]


@njit(inline="always", fastmath=True, cache=True)
def dweights_1d(u, order):
    """Derivatives d/du of the (order + 1) weights of `weights_1d` (same first node)."""
    if order == 2:
        base = int(math.floor(u + 0.5)) - 1
        f = u - base  # in [0.5, 1.5)
        return base, -(1.5 - f), -2.0 * (f - 1.0), f - 0.5, 0.0
    base = int(math.floor(u)) - 1
    f = u - base  # in [1, 2)
    d1 = f - 1.0
    d2 = 2.0 - f
    return (base, -0.5 * (2.0 - f) ** 2, 1.5 * d1 * d1 - 2.0 * d1, -(1.5 * d2 * d2 - 2.0 * d2), 0.5 * d1 * d1)


@njit(parallel=True, fastmath=True, cache=True)
def grad_interp_bspline(g, dx, x, out, order=3):
    """Gradient of the B-spline interpolant of g (nx, ny) at x [n, 2]: out [n, 2] =
    sum_c g[c] grad w_c(x_p) [units of g / length]; nodes outside the grid dropped. Exact for
    fields the spline reproduces (linear ones, away from the edges)."""
    nx, ny = g.shape
    inv = 1.0 / dx
    npts = order + 1
    for p in prange(x.shape[0]):
        u = x[p, 0] * inv - 0.5
        v = x[p, 1] * inv - 0.5
        bi, a0, a1, a2, a3 = weights_1d(u, order)
        bj, b0, b1, b2, b3 = weights_1d(v, order)
        _, da0, da1, da2, da3 = dweights_1d(u, order)
        _, db0, db1, db2, db3 = dweights_1d(v, order)
        bi = _clamp_base(bi, nx, order)
        bj = _clamp_base(bj, ny, order)
        gx = 0.0
        gy = 0.0
        for a in range(npts):
            i = bi + a
            if i < 0 or i >= nx:
                continue
            wa = _pick(a, a0, a1, a2, a3)
            dwa = _pick(a, da0, da1, da2, da3)
            for b in range(npts):
                j = bj + b
                if j < 0 or j >= ny:
                    continue
                gx += g[i, j] * dwa * _pick(b, b0, b1, b2, b3)
                gy += g[i, j] * wa * _pick(b, db0, db1, db2, db3)
        out[p, 0] = gx * inv
        out[p, 1] = gy * inv


def make_scratch(shape, k: int = 1) -> np.ndarray:
    """Scratch for `splat_bspline` on a grid `shape` (nx, ny) with k components per cell."""
    return np.empty((numba.get_num_threads(), int(shape[0]) * int(shape[1]) * int(k)))
