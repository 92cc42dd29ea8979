"""Partition-of-unity particle <-> grid transfers with tensor-product B-splines (issue 7).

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
    density grid: rho_c  = sum_j m_j w_c(x_j) / dx^2   (`density_bspline`) [mass / length^2]

Rest density: a lattice of spacing dx with mass m per particle gives exactly m / dx^2. The
WCSPH particle mass is calibrated to rho0 / S (S = 1.0008 / h^2, `nnsph.sph.boundary.
particle_mass`) so that the SPH sum of a rest lattice is rho0; on the B-spline grid that same
lattice reads m / dx^2 = 0.99914 rho0, so use `rest_density_bspline(m, dx)` as the rest
density of the equation of state (what `pseudo_pressure_grid_bspline` does), or the rest
state gets a spurious -34 kPa (clamped to 0) of pseudo pressure.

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

from nnsph.grid.features import pseudo_pressure
from nnsph.grid.transfer import sum_private

ORDERS = (2, 3)  # quadratic, cubic


@njit(inline="always", fastmath=True, cache=True)
def _weights_1d(u, order):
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
            bi, a0, a1, a2, a3 = _weights_1d(x[p, 0] * inv - 0.5, order)
            bj, b0, b1, b2, b3 = _weights_1d(x[p, 1] * inv - 0.5, order)
            bi = _clamp_base(bi, nx, order)
            bj = _clamp_base(bj, ny, order)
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
        bi, a0, a1, a2, a3 = _weights_1d(x[p, 0] * inv - 0.5, order)
        bj, b0, b1, b2, b3 = _weights_1d(x[p, 1] * inv - 0.5, order)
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
def _dweights_1d(u, order):
    """Derivatives d/du of the (order + 1) weights of `_weights_1d` (same first node)."""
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
        bi, a0, a1, a2, a3 = _weights_1d(u, order)
        bj, b0, b1, b2, b3 = _weights_1d(v, order)
        _, da0, da1, da2, da3 = _dweights_1d(u, order)
        _, db0, db1, db2, db3 = _dweights_1d(v, order)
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


def density_bspline(x, m, dx, out, scratch, order=2):
    """Density grid rho_c = sum_j m_j w_c(x_j) / dx^2 [mass / length^2] into out (nx, ny).

    m: particle mass, a scalar or [n]. Exactly conserves mass: sum(out) dx^2 = sum_j m_j for
    particles at least 1.5 (quadratic) / 2 (cubic) cells inside the grid."""
    n = x.shape[0]
    q = np.empty(n) if np.ndim(m) == 0 else np.ascontiguousarray(m, dtype=np.float64).copy()
    if np.ndim(m) == 0:
        q.fill(float(m))
    q *= 1.0 / (dx * dx)
    splat_bspline(x, q, dx, out, scratch, order)
    return out


def rest_density_bspline(m: float, dx: float) -> float:
    """Grid density of a rest lattice (one particle of mass m per cell): m / dx^2."""
    return float(m) / (dx * dx)


def pseudo_pressure_grid_bspline(x, m, rho0, p0, gamma, dx, shape, order=2, scratch=None,
                                 x_extra=None, m_extra=None, wall_pressure=False, min_weight=0.05):
    """Pseudo-pressure pipeline of thesis 4.1.2 with B-spline transfers throughout.

    density grid (`density_bspline`) -> density at the particles (`interp_bspline`) ->
    clamped Tait EOS with rest density rho0 [mass / length^2] and stiffness p0 [pressure] ->
    pressure grid p_c = sum_j p_j V_j w_c(x_j) / dx^2 = sum_j p_j w_c(x_j) (V_j = dx^2).

    x [n, 2] fluid positions; m mass (scalar or [n]); shape (nx, ny). Optional x_extra
    [nb, 2], m_extra: extra mass (e.g. the WCSPH boundary particles at the solid cell centres)
    added to the density grid, so fluid next to a wall sees a full neighbourhood. With
    wall_pressure=True the extra particles also enter the pressure grid, each with the
    Shepard mean of the fluid pressures around it, p_w = sum_j p_j w_c / sum_j w_c read off
    the grid at x_w (a grid version of the boundary pressure extrapolation of Adami, Hu &
    Adams 2012, without its hydrostatic term; 0 where the fluid weight is below min_weight),
    so the pressure grid does not drop to zero at walls.
    Returns (p_grid (nx, ny), rho_grid (nx, ny), rho_particles [n], p_particles [n]).
    """
    if scratch is None:
        scratch = make_scratch(shape)
    rho_grid = np.zeros(shape)
    density_bspline(x, m, dx, rho_grid, scratch, order)
    if x_extra is not None and len(x_extra):
        extra = np.zeros(shape)
        density_bspline(np.ascontiguousarray(x_extra, dtype=np.float64), m if m_extra is None else m_extra,
                        dx, extra, scratch, order)
        rho_grid += extra
    rho_p = np.empty(x.shape[0])
    interp_bspline(rho_grid, dx, x, rho_p, order)
    p_p = np.empty(x.shape[0])
    pseudo_pressure(rho_p, float(rho0), float(p0), float(gamma), p_p)
    p_grid = np.zeros(shape)
    splat_bspline(x, p_p, dx, p_grid, scratch, order)
    if wall_pressure and x_extra is not None and len(x_extra):
        xw = np.ascontiguousarray(x_extra, dtype=np.float64)
        wsum = np.zeros(shape)
        splat_bspline(x, np.ones(x.shape[0]), dx, wsum, scratch, order)
        num = np.empty(xw.shape[0])
        den = np.empty(xw.shape[0])
        interp_bspline(p_grid, dx, xw, num, order)
        interp_bspline(wsum, dx, xw, den, order)
        p_w = np.where(den > min_weight, num / np.maximum(den, min_weight), 0.0)
        wall = np.zeros(shape)
        splat_bspline(xw, p_w, dx, wall, scratch, order)
        p_grid += wall
    return p_grid, rho_grid, rho_p, p_p
