"""Grid-EOS pressure force: a neighbour-free physics baseline for the neural models.

`--model grid_eos`. No network: the pressure lives on the grid and the force is its
energy-consistent gradient. Per step, for the fluid in the simulation's order:

1. density grid rho_c = sum_j m w_c(x_j) / dx^2 + rho_b,c with cubic B-spline weights w_c
   (partition of unity: a rest lattice reads exactly rho_rest = m / dx^2 at any offset, thesis
   6.1's problem gone); rho_b the static boundary particles' share, splatted once per scene;
2. clamped Tait EOS on the grid, p_c = max(0, B ((rho_c / rho_rest)^gamma - 1));
3. f_i = -m sum_c phi_c grad w_c(x_i) with phi_c = p_c / (rho_c rho0 / rho_rest), which is
   -dE/dx_i for the grid energy E = sum_c dx^2 psi(rho_c), psi' = phi (`grid_energy`): no
   force can pump energy into the fluid, which the per-cell regressions do.

out.rho, out.p get the interpolated density (in rho0 units) and pressure. The walls enter
through the flag grid only: every solid cell within the kernel support of a fluid cell holds
one wall mass m_b at its centre (`nnsph.sph.boundary.boundary_particles` of the solid mask),
splatted once per scene into rho_b, so a wall cell reads as fluid at rest density and the wall
pressure is the EOS of that density; the model reads no neighbour data.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

import numba

from nnsph.grid.bspline import _clamp_base, dweights_1d, _pick, weights_1d, splat_bspline
from nnsph.pressure.base import PressureModel
from nnsph.scene.config import Scene
from nnsph.sph.boundary import boundary_particles
from nnsph.sph.params import SPHParams
from nnsph.util.timers import OFF

GRID_EOS = "grid_eos"  # the --model preset
ORDER = 3  # cubic B-splines


@njit(parallel=True, fastmath=True, cache=True)
def eos_on_grid(rho, rho_rest, B, gamma, rho_scale, p, phi):
    """p (nx, ny) = max(0, B ((rho / rho_rest)^gamma - 1)) and phi = p / (rho * rho_scale)."""
    nx, ny = rho.shape
    ig = int(gamma)
    integral = ig == gamma
    for i in prange(nx):
        for j in range(ny):
            r = rho[i, j] / rho_rest
            if r <= 1.0:  # clamped: most cells (air, the fluid's rarefied rim) cost one test
                p[i, j] = 0.0
                phi[i, j] = 0.0
                continue
            pp = B * ((r**ig if integral else r**gamma) - 1.0)
            p[i, j] = pp
            phi[i, j] = pp / (rho[i, j] * rho_scale)


@njit(parallel=True, fastmath=True, cache=True)
def grid_to_particles_eos(rho, p, phi, dx, x, m, rho_scale, f_out, rho_out, p_out):
    """Step 3 in one pass over the particles x [n, 2], with the cubic B-spline weights and their
    gradients evaluated once per particle: f_out [n, 2] = -m sum_c phi_c grad w_c(x), rho_out [n]
    = rho_scale sum_c w_c rho_c (rho0 units), p_out [n] = sum_c w_c p_c; grids (nx, ny). Nodes
    outside the grid are dropped (as `nnsph.grid.bspline`)."""
    nx, ny = rho.shape
    inv = 1.0 / dx
    for q in prange(x.shape[0]):
        u = x[q, 0] * inv - 0.5
        v = x[q, 1] * inv - 0.5
        bi, a0, a1, a2, a3 = weights_1d(u, ORDER)
        bj, b0, b1, b2, b3 = weights_1d(v, ORDER)
        _, da0, da1, da2, da3 = dweights_1d(u, ORDER)
        _, db0, db1, db2, db3 = dweights_1d(v, ORDER)
        bi = _clamp_base(bi, nx, ORDER)
        bj = _clamp_base(bj, ny, ORDER)
        gx = 0.0
        gy = 0.0
        sr = 0.0
        sp = 0.0
        for a in range(ORDER + 1):
            i = bi + a
            if i < 0 or i >= nx:
                continue
            wa = _pick(a, a0, a1, a2, a3)
            dwa = _pick(a, da0, da1, da2, da3)
            for b in range(ORDER + 1):
                j = bj + b
                if j < 0 or j >= ny:
                    continue
                wb = _pick(b, b0, b1, b2, b3)
                f = phi[i, j]
                gx += f * dwa * wb
                gy += f * wa * _pick(b, db0, db1, db2, db3)
                w = wa * wb
                sr += w * rho[i, j]
                sp += w * p[i, j]
        f_out[q, 0] = -m * gx * inv
        f_out[q, 1] = -m * gy * inv
        rho_out[q] = sr * rho_scale
        p_out[q] = sp


def grid_energy(rho: np.ndarray, rho_rest: float, B: float, gamma: float, rho_scale: float, dx: float) -> float:
    """E = sum_c dx^2 psi(rho_c), psi(rho) = int_rho_rest^rho p(r) / (r rho_scale) dr for the clamped
    Tait p: (B / rho_scale) (((rho / rho_rest)^gamma - 1) / gamma - ln(rho / rho_rest)) above rho_rest."""
    r = np.maximum(np.asarray(rho, dtype=np.float64) / rho_rest, 1.0)
    return float(dx * dx * (B / rho_scale) * ((r**gamma - 1.0) / gamma - np.log(r)).sum())


class GridEOSPressure(PressureModel):
    """`PressureModel` of the module docstring; buffers sized once (per-particle ones on the first call)."""

    name = GRID_EOS

    def __init__(self, scene: Scene, P: SPHParams):
        super().__init__()
        self.P = P
        self.dx = scene.dx
        self.shape = scene.shape
        self.rho_rest = P.m / self.dx**2
        self.rho_scale = P.rho0 / self.rho_rest  # grid density -> SPH density units
        self._scratch = np.empty((numba.config.NUMBA_NUM_THREADS, self.shape[0] * self.shape[1]))
        self.rho = np.zeros(self.shape)
        self.p = np.zeros(self.shape)
        self.phi = np.zeros(self.shape)
        self.rho_b = self._boundary(boundary_particles(scene.solid_mask(), P.dx))
        self.q = np.empty(0)
        self.notes: list[str] = []

    def _boundary(self, xb: np.ndarray) -> np.ndarray:
        rho_b = np.zeros(self.shape)
        if len(xb):
            splat_bspline(xb, np.full(len(xb), self.P.mb / self.dx**2), self.dx, rho_b, self._scratch[:1], ORDER)
        return rho_b

    def density_grid(self, x: np.ndarray) -> np.ndarray:
        """rho (nx, ny) [mass / length^2] of fluid x [n, 2] and the boundary particles (splatted once)."""
        if self.q.shape[0] != x.shape[0]:
            self.q = np.full(x.shape[0], self.P.m / self.dx**2)
        splat_bspline(x, self.q, self.dx, self.rho, self._scratch[: numba.get_num_threads()], ORDER)
        self.rho += self.rho_b
        return self.rho

    def __call__(self, x, v, P, out, nbrs=None, timers=OFF):
        with timers.section("density_grid"):
            rho = self.density_grid(x)
        with timers.section("pseudo_pressure_grid"):
            eos_on_grid(rho, self.rho_rest, P.B, P.gamma, self.rho_scale, self.p, self.phi)
        with timers.section("interpolation"):
            self.forces(x, rho, out.rho, out.p, out.f)

    def forces(self, x, rho, rho_out, p_out, f_out):
        """Step 3 from the grids rho, self.p and self.phi: f_out = -m sum_c phi_c grad w_c(x), and the
        interpolated density (rho0 units) and pressure at x [n, 2]."""
        grid_to_particles_eos(rho, self.p, self.phi, self.dx, x, self.P.m, self.rho_scale, f_out, rho_out, p_out)
