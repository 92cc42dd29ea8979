"""Grid-EOS pressure force: a neighbour-free physics baseline for the neural models (issue 7).

`--model grid_eos`. No network: the pressure lives on the grid and the force is its
energy-consistent gradient. Per step, for the fluid in the simulation's order:

1. density grid rho_c = sum_j m w_c(x_j) / dx^2 + rho_b,c with cubic B-spline weights w_c
   (partition of unity: a rest lattice reads exactly rho_rest = m / dx^2 at any offset, thesis
   6.1's problem gone); rho_b the static boundary particles' share, splatted once per scene;
2. clamped Tait EOS on the grid, p_c = max(0, B ((rho_c / rho_rest)^gamma - 1));
3. f_i = -m sum_c phi_c grad w_c(x_i) with phi_c = p_c / (rho_c rho0 / rho_rest), which is
   -dE/dx_i for the grid energy E = sum_c dx^2 psi(rho_c), psi' = phi (`grid_energy`): no
   force can pump energy into the fluid, which the per-cell regressions do.

rho_out, p_out get the interpolated density (in rho0 units) and pressure. Measured in
`docs/ablation/grid_pressure.md`: calmer than WCSPH at rest, no bursts, 5-22x its compression over 150 frames
(5.6-52x over 300).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from nnsph.grid.bspline import grad_interp_bspline, interp_bspline, splat_bspline
from nnsph.neural.pressure import GRID_EOS  # the --model value
from nnsph.scene.config import Scene
from nnsph.sph.solver import SPHParams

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
            pp = max(B * ((r**ig if integral else r**gamma) - 1.0), 0.0)
            p[i, j] = pp
            phi[i, j] = pp / (rho[i, j] * rho_scale) if pp > 0.0 else 0.0


def grid_energy(rho: np.ndarray, rho_rest: float, B: float, gamma: float, rho_scale: float, dx: float) -> float:
    """E = sum_c dx^2 psi(rho_c), psi(rho) = int_rho_rest^rho p(r) / (r rho_scale) dr for the clamped
    Tait p: (B / rho_scale) (((rho / rho_rest)^gamma - 1) / gamma - ln(rho / rho_rest)) above rho_rest."""
    r = np.maximum(np.asarray(rho, dtype=np.float64) / rho_rest, 1.0)
    return float(dx * dx * (B / rho_scale) * ((r**gamma - 1.0) / gamma - np.log(r)).sum())


class GridEOSPressure:
    """`PressureModel` of the module docstring; buffers sized once (per-particle ones on the first call)."""

    name = GRID_EOS
    fuses_viscosity = False

    class model:  # what `nnsph evaluate` reports as the model path
        path = GRID_EOS

    def __init__(self, scene: Scene):
        P = SPHParams.from_scene(scene)
        self.P = P
        self.dx = scene.dx
        self.shape = scene.shape
        self.rho_rest = P.m / self.dx**2
        self.rho_scale = P.rho0 / self.rho_rest  # grid density -> SPH density units
        self.scratch = np.empty((1, self.shape[0] * self.shape[1]))
        self.rho = np.zeros(self.shape)
        self.p = np.zeros(self.shape)
        self.phi = np.zeros(self.shape)
        self.rho_b = None
        self.q = np.empty(0)
        self.grad = np.empty((0, 2))
        self.notes: list[str] = []

    def _boundary(self, xb: np.ndarray) -> np.ndarray:
        rho_b = np.zeros(self.shape)
        if len(xb):
            splat_bspline(xb, np.full(len(xb), self.P.mb / self.dx**2), self.dx, rho_b, self.scratch, ORDER)
        return rho_b

    def density_grid(self, x: np.ndarray, xb: np.ndarray) -> np.ndarray:
        """rho (nx, ny) [mass / length^2] of fluid x [n, 2] and boundary particles xb (splatted once)."""
        if self.rho_b is None:
            self.rho_b = self._boundary(xb)
        if self.q.shape[0] != x.shape[0]:
            self.q = np.full(x.shape[0], self.P.m / self.dx**2)
            self.grad = np.empty((x.shape[0], 2))
        splat_bspline(x, self.q, self.dx, self.rho, self.scratch, ORDER)
        self.rho += self.rho_b
        return self.rho

    def __call__(self, sim, rho_out, p_out, f_out, a_out):
        P, t = self.P, sim.timers
        with t.section("density_grid"):
            rho = self.density_grid(sim.x, sim.xb)
        with t.section("pseudo_pressure_grid"):
            eos_on_grid(rho, self.rho_rest, P.B, P.gamma, self.rho_scale, self.p, self.phi)
        with t.section("interpolation"):
            self.forces(sim.x, rho, rho_out, p_out, f_out)

    def forces(self, x, rho, rho_out, p_out, f_out):
        """Step 3 from the grids rho, self.p and self.phi: f_out = -m sum_c phi_c grad w_c(x), and the
        interpolated density (rho0 units) and pressure at x [n, 2]."""
        grad_interp_bspline(self.phi, self.dx, x, self.grad, ORDER)
        np.multiply(self.grad, -self.P.m, out=f_out)
        interp_bspline(rho, self.dx, x, rho_out, ORDER)
        rho_out *= self.rho_scale
        interp_bspline(self.p, self.dx, x, p_out, ORDER)


class GridEOSResidual:
    """`PressureModel`: the grid-EOS force plus a per-cell network's force (`NeuralPressure`) on
    top of it, f_i = f_i^gridEOS + f_i^net. A model file gets it when its meta has
    `"base": "grid_eos"` (`nnsph.neural.pressure.neural_pressure_model`); the viscosity and
    the reported rho / p are the grid EOS's. Trained by `validation/rollout_trial.py --base
    grid_eos` (a residual fitted one step at a time sprays: `docs/ablation/residual.md`)."""

    fuses_viscosity = False

    def __init__(self, scene: Scene, model, backend: str = "numba"):
        from nnsph.neural.pressure import NeuralPressure

        self.geos = GridEOSPressure(scene)
        self.net = NeuralPressure(scene, model, backend)
        self.name = "grid_eos+neural"
        self.model = model
        self.notes = self.net.notes
        self._f = self._rho = self._p = None

    @property
    def active_total(self):
        return self.net.active_total

    @property
    def calls(self):
        return self.net.calls

    def __call__(self, sim, rho_out, p_out, f_out, a_out):
        if self._f is None or self._f.shape != f_out.shape:
            self._f, self._rho, self._p = np.empty_like(f_out), np.empty_like(rho_out), np.empty_like(p_out)
        self.net(sim, self._rho, self._p, self._f, a_out)
        self.geos(sim, rho_out, p_out, f_out, a_out)
        f_out += self._f
