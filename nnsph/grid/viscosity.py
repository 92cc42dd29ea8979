"""Viscosity on the grid: the neighbour-free replacement of Monaghan's artificial viscosity
(thesis 8.1: "a third grid would have to be introduced for velocities").

Per step, with the bilinear (area) weights w_ic of particle i on cell centre c (thesis 4.1.4,
the transfer of the pressure force; sum_c w_ic = 1):

1. mass and momentum grids M_c = sum_i m w_ic, P_c = sum_i m w_ic v_i; grid velocity
   u_c = P_c / M_c (0 in empty cells);
2. viscous cell force, a mass-weighted flux Laplacian over the four face neighbours d:

       F_c = (nu / h^2) sum_d mu_cd (u_d - u_c),   mu_cd = 2 M_c M_d / (M_c + M_d)

   mu_cd = mu_dc, so every flux leaves one cell and enters the other: sum_c F_c = 0 (momentum
   conserved), and sum_c u_c . F_c = -(nu / 2h^2) sum_{c,d} mu_cd |u_d - u_c|^2 <= 0 (it only
   dissipates). The harmonic mean vanishes with either mass, so an empty cell (air) couples to
   nothing (a free surface is stress-free), and mu_cd / M_c <= 2 keeps the acceleration of a
   nearly empty cell bounded;
3. no-slip walls (`no_slip`): a solid neighbour d (flag grid) is a ghost cell at rest,
   u_d = 0 with mu_cd = M_c; free slip: no flux to solid cells. A solid cell itself gets no
   force (the share near-wall particles put there stays unforced); both only dissipate;
4. back to the particles by mass share, a_i = sum_c w_ic F_c / M_c. Then
   sum_i m a_i = sum_c F_c and sum_i m v_i . a_i = sum_c u_c . F_c: the particle momentum and
   kinetic energy change exactly as the grid's;
5. sub-cell damping: the grid sees only cell means, so particle velocities that differ within
   a cell (which Monaghan's pair term damps, strongly for close approaching pairs) would stay
   undamped, and particles clump. They relax towards the interpolated grid velocity,
   a_i += r (sum_c w_ic u_c - v_i), at r = `SUBCELL_RATE` nu / h^2 = 25 alpha c0 / h (the order
   of Monaghan's rate for a close pair, alpha c0 / h times its kernel sum), at most 1 / dt (a
   step then blends at most fully to the grid velocity). It conserves momentum exactly
   (sum_i m w_ic u_c summed is sum_c M_c u_c = sum_i m v_i) and only dissipates
   (sum_i m v_i . a_i = r (sum_c M_c |u_c|^2 - sum_i m |v_i|^2) <= 0, per cell by Jensen).

nu: the kinematic viscosity of Monaghan's artificial viscosity, alpha h c0 / 8 in 2D
(Monaghan 2005, Rep. Prog. Phys. 68, 1703). Explicit stability: a cell's rate is at
most 8 nu / h^2, so dt nu / h^2 <= 1/4; with dt = cfl h / c0 this is alpha cfl / 8 (0.004 for
alpha = 0.08, cfl = 0.4); the sub-cell damping's dt r = min(25 alpha cfl, 1) <= 1 < 2.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

from nnsph.grid.transfer import _bilinear
from nnsph.util.timers import OFF, Timers

SUBCELL_RATE = 200.0  # sub-cell damping rate in units of nu / h^2 (step 5; docs/grid_viscosity.md)


def monaghan_kinematic_viscosity(alpha: float, h: float, c0: float) -> float:
    """nu = alpha h c0 / 8 [length^2 / s]: the shear viscosity of Monaghan's artificial viscosity
    in 2D (Monaghan 2005, Rep. Prog. Phys. 68, 1703)."""
    return alpha * h * c0 / 8.0


@njit(parallel=True, fastmath=True, cache=True)
def node_box(x, dx, nx, ny, chunk_box, box):
    """box int64 [4] = (i_lo, i_hi, j_lo, j_hi), inclusive: the cells that are bilinear nodes of
    some particle x [n, 2] (the only cells the grid viscosity reads or writes); chunk_box int64
    [nchunks, 4] scratch, one row per chunk of particles."""
    n = x.shape[0]
    nchunks = chunk_box.shape[0]
    for t in prange(nchunks):
        ilo, ihi, jlo, jhi = nx, -1, ny, -1
        for p in range(t * n // nchunks, (t + 1) * n // nchunks):
            i0, j0, _, _ = _bilinear(x[p, 0], x[p, 1], dx, nx, ny)
            ilo = min(ilo, i0)
            ihi = max(ihi, i0 + 1)
            jlo = min(jlo, j0)
            jhi = max(jhi, j0 + 1)
        chunk_box[t, 0] = ilo
        chunk_box[t, 1] = ihi
        chunk_box[t, 2] = jlo
        chunk_box[t, 3] = jhi
    box[0], box[1], box[2], box[3] = nx, -1, ny, -1
    for t in range(nchunks):
        box[0] = min(box[0], chunk_box[t, 0])
        box[1] = max(box[1], chunk_box[t, 1])
        box[2] = min(box[2], chunk_box[t, 2])
        box[3] = max(box[3], chunk_box[t, 3])


@njit(parallel=True, fastmath=True, cache=True)
def splat_mass_momentum(x, v, m, dx, box, out, scratch):
    """out (nx, ny, 3) = sum_i w_ic (m, m v_x, m v_y) inside `box` (`node_box` of x; cells
    outside it are left alone): mass and momentum grids from the bilinear weights of x [n, 2]
    (cell centres as nodes, `_bilinear`), v [n, 2]; private grid per thread, then a reduction;
    scratch [nchunks, >= 3 nx ny]."""
    nx, ny = out.shape[0], out.shape[1]
    n = x.shape[0]
    nchunks = scratch.shape[0]
    ilo, ihi, jlo, jhi = box[0], box[1], box[2], box[3]
    out_flat = out.reshape(3 * nx * ny)
    for t in prange(nchunks):
        buf = scratch[t] if nchunks > 1 else out_flat
        for i in range(ilo, ihi + 1):
            for c in range(3 * (i * ny + jlo), 3 * (i * ny + jhi + 1)):
                buf[c] = 0.0
        for p in range(t * n // nchunks, (t + 1) * n // nchunks):
            i0, j0, fx, fy = _bilinear(x[p, 0], x[p, 1], dx, nx, ny)
            mx = m * v[p, 0]
            my = m * v[p, 1]
            c00 = 3 * (i0 * ny + j0)
            c10 = c00 + 3 * ny
            w00 = (1.0 - fx) * (1.0 - fy)
            w01 = (1.0 - fx) * fy
            w10 = fx * (1.0 - fy)
            w11 = fx * fy
            buf[c00] += w00 * m
            buf[c00 + 1] += w00 * mx
            buf[c00 + 2] += w00 * my
            buf[c00 + 3] += w01 * m
            buf[c00 + 4] += w01 * mx
            buf[c00 + 5] += w01 * my
            buf[c10] += w10 * m
            buf[c10 + 1] += w10 * mx
            buf[c10 + 2] += w10 * my
            buf[c10 + 3] += w11 * m
            buf[c10 + 4] += w11 * mx
            buf[c10 + 5] += w11 * my
    if nchunks > 1:
        for i in prange(ilo, ihi + 1):
            for c in range(3 * (i * ny + jlo), 3 * (i * ny + jhi + 1)):
                acc = 0.0
                for t in range(nchunks):
                    acc += scratch[t, c]
                out_flat[c] = acc


@njit(parallel=True, fastmath=True, cache=True)
def grid_velocity(mp, box, u):
    """u (nx, ny, 2) = P_c / M_c from mp (nx, ny, 3) inside `box`, 0 in empty cells."""
    for i in prange(box[0], box[1] + 1):
        for j in range(box[2], box[3] + 1):
            mass = mp[i, j, 0]
            if mass > 0.0:
                inv = 1.0 / mass
                u[i, j, 0] = mp[i, j, 1] * inv
                u[i, j, 1] = mp[i, j, 2] * inv
            else:
                u[i, j, 0] = 0.0
                u[i, j, 1] = 0.0


@njit(inline="always", fastmath=True, cache=True)
def _flux(mp, u, solid, no_slip, mc, ux, uy, a, b, box):
    """(mu_cd / M_c) (u_d - u_c) of face neighbour d = (a, b) of a cell of mass mc, velocity
    (ux, uy); cells outside the grid pass no flux, cells outside `box` are empty."""
    nx, ny = solid.shape
    if a < 0 or a >= nx or b < 0 or b >= ny:
        return 0.0, 0.0
    if solid[a, b]:
        if no_slip:  # ghost at rest, mu = M_c
            return -ux, -uy
        return 0.0, 0.0
    if a < box[0] or a > box[1] or b < box[2] or b > box[3]:
        return 0.0, 0.0
    md = mp[a, b, 0]
    if md > 0.0:
        r = 2.0 * md / (mc + md)  # mu_cd / M_c
        return r * (u[a, b, 0] - ux), r * (u[a, b, 1] - uy)
    return 0.0, 0.0


@njit(parallel=True, fastmath=True, cache=True)
def viscous_cell_acceleration(mp, u, solid, k, no_slip, box, acc):
    """acc (nx, ny, 2) = F_c / M_c [length / s^2] of the module docstring's steps 2-3 inside
    `box`, from the mass and momentum grids mp (nx, ny, 3) and the grid velocity u (nx, ny, 2)
    (`grid_velocity`); solid (nx, ny) bool flag grid; k = nu / h^2 [1 / s]. No flux crosses the
    grid's edge (a scene's grid ends in wall cells). Zero in empty and solid cells."""
    for i in prange(box[0], box[1] + 1):
        for j in range(box[2], box[3] + 1):
            mc = mp[i, j, 0]
            ax = 0.0
            ay = 0.0
            if mc > 0.0 and not solid[i, j]:
                ux = u[i, j, 0]
                uy = u[i, j, 1]
                fx, fy = _flux(mp, u, solid, no_slip, mc, ux, uy, i + 1, j, box)
                ax += fx
                ay += fy
                fx, fy = _flux(mp, u, solid, no_slip, mc, ux, uy, i - 1, j, box)
                ax += fx
                ay += fy
                fx, fy = _flux(mp, u, solid, no_slip, mc, ux, uy, i, j + 1, box)
                ax += fx
                ay += fy
                fx, fy = _flux(mp, u, solid, no_slip, mc, ux, uy, i, j - 1, box)
                ax += fx
                ay += fy
            acc[i, j, 0] = k * ax
            acc[i, j, 1] = k * ay


@njit(parallel=True, fastmath=True, cache=True)
def interpolate_acceleration(acc, u, relax, dx, x, v, a_out):
    """a_out [n, 2] = sum_c w_ic (acc_c + relax u_c) - relax v_i: the mass-share transfer back to
    the particles x, v [n, 2] (bilinear, as `splat_mass_momentum`) with the sub-cell damping of
    rate relax [1 / s] (step 5); acc, u (nx, ny, 2)."""
    nx, ny = acc.shape[0], acc.shape[1]
    for p in prange(x.shape[0]):
        i0, j0, fx, fy = _bilinear(x[p, 0], x[p, 1], dx, nx, ny)
        w00 = (1.0 - fx) * (1.0 - fy)
        w01 = (1.0 - fx) * fy
        w10 = fx * (1.0 - fy)
        w11 = fx * fy
        for d in range(2):
            a00 = acc[i0, j0, d] + relax * u[i0, j0, d]
            a01 = acc[i0, j0 + 1, d] + relax * u[i0, j0 + 1, d]
            a10 = acc[i0 + 1, j0, d] + relax * u[i0 + 1, j0, d]
            a11 = acc[i0 + 1, j0 + 1, d] + relax * u[i0 + 1, j0 + 1, d]
            a_out[p, d] = w00 * a00 + w01 * a01 + w10 * a10 + w11 * a11 - relax * v[p, d]


@njit(cache=True)
def grid_viscosity(x, v, m, dx, k, relax, solid, no_slip, mp, u, acc, scratch, chunk_box, box, a_out):
    """Steps 1-5 of the module docstring in one call: viscous acceleration a_out [n, 2]
    [length / s^2] of particles x, v [n, 2] of mass m; k = nu / h^2, relax the sub-cell damping
    rate [1 / s]; buffers mp (nx, ny, 3),
    u and acc (nx, ny, 2), scratch [threads, >= 3 nx ny], chunk_box int64 [threads, 4], box
    int64 [4]. Grid passes run over the particles' node box only (`node_box`)."""
    nx, ny = solid.shape
    node_box(x, dx, nx, ny, chunk_box, box)
    splat_mass_momentum(x, v, m, dx, box, mp, scratch)
    grid_velocity(mp, box, u)
    viscous_cell_acceleration(mp, u, solid, k, no_slip, box, acc)
    interpolate_acceleration(acc, u, relax, dx, x, v, a_out)


class GridViscosity:
    """The grid viscosity of one run: buffers for the grid of the flag grid `solid` (nx, ny)
    bool; cell size dx, smoothing length h [length], particle mass m, kinematic viscosity nu
    [length^2 / s] (`make_simulation` passes `monaghan_kinematic_viscosity` of the scene),
    no_slip walls or not, time step dt [s] (caps the sub-cell rate at 1 / dt), subcell_rate in
    units of nu / h^2.

    Call ``visc(x, v, a_out, timers)``: viscous acceleration a_out [n, 2] [length / s^2] of the
    fluid x, v [n, 2]. Timer sections: "viscosity" (the whole call), and within it, when timed,
    "velocity_grid" (step 1), "viscous_forces" (2-3), "viscosity_interpolation" (4-5); otherwise
    the steps run as one compiled call. Needs no neighbour data.
    """

    SECTIONS = ("velocity_grid", "viscous_forces", "viscosity_interpolation")

    name = "grid"

    def __init__(self, solid: np.ndarray, dx: float, h: float, m: float, nu: float, no_slip: bool,
                 dt: float, subcell_rate: float = SUBCELL_RATE):
        nx, ny = solid.shape
        self.solid = np.ascontiguousarray(solid, dtype=np.bool_)
        self.dx, self.m, self.nu, self.no_slip = float(dx), float(m), float(nu), bool(no_slip)
        self.k = self.nu / (h * h)
        self.relax = min(subcell_rate * self.k, 1.0 / dt)  # [1 / s], step 5
        self.mp = np.zeros((nx, ny, 3))
        self.u = np.zeros((nx, ny, 2))
        self.acc = np.zeros((nx, ny, 2))
        self._scratch = np.empty((numba.config.NUMBA_NUM_THREADS, 3 * nx * ny))
        self._chunk_box = np.zeros((numba.config.NUMBA_NUM_THREADS, 4), dtype=np.int64)
        self.box = np.zeros(4, dtype=np.int64)

    def __call__(self, x: np.ndarray, v: np.ndarray, a_out: np.ndarray, timers: Timers = OFF) -> None:
        nt = numba.get_num_threads()
        scratch, chunk_box = self._scratch[:nt], self._chunk_box[:nt]
        with timers.section("viscosity"):
            if not any(timers.wants(name) for name in self.SECTIONS):
                grid_viscosity(x, v, self.m, self.dx, self.k, self.relax, self.solid, self.no_slip, self.mp, self.u,
                               self.acc, scratch, chunk_box, self.box, a_out)
                return
            with timers.section("velocity_grid"):
                node_box(x, self.dx, self.solid.shape[0], self.solid.shape[1], chunk_box, self.box)
                splat_mass_momentum(x, v, self.m, self.dx, self.box, self.mp, scratch)
            with timers.section("viscous_forces"):
                grid_velocity(self.mp, self.box, self.u)
                viscous_cell_acceleration(self.mp, self.u, self.solid, self.k, self.no_slip, self.box, self.acc)
            with timers.section("viscosity_interpolation"):
                interpolate_acceleration(self.acc, self.u, self.relax, self.dx, x, v, a_out)


def shear_decay_rate(nu: float, width: float) -> float:
    """Decay rate nu (pi / width)^2 [1 / s] of the first mode u_x = U sin(pi y / width) of a
    channel flow between walls at rest a distance `width` apart (du/dt = nu d^2u/dy^2)."""
    return nu * (math.pi / width) ** 2
