"""Reference pressure force: SPH density summation, Tait EOS, symmetric pressure force (thesis 3.1)."""

from __future__ import annotations

import numpy as np

from nnsph.pressure.base import Forces, PressureModel
from nnsph.sph.density import density
from nnsph.sph.eos import pressure
from nnsph.sph.forces import pressure_force, pressure_viscosity, wall_pressure
from nnsph.sph.neighbours import Neighbours
from nnsph.sph.params import SPHParams
from nnsph.util.timers import OFF, Timers


class WCSPHPressure(PressureModel):
    """WCSPH's `PressureModel`: density by summation over fluid and boundary particles, Tait
    pressure, Adami wall pressure, symmetric pressure force (`nnsph.sph.forces`).

    The pressure force and the artificial viscosity share one neighbour pass
    (`pressure_viscosity`); `fuse=False` runs the pressure part alone and leaves the viscosity
    to the step (same result, for tests and the per-operation benchmark).
    """

    name = "wcsph"
    needs_neighbours = True

    def __init__(self, fuse: bool = True):
        super().__init__()
        self.fuses_viscosity = fuse
        self.p_rho2 = np.empty(0)  # p / rho^2 of the fluid
        self.ab = np.empty(0)      # p_b / rho_b^2 of the boundary particles

    def __call__(self, x: np.ndarray, v: np.ndarray, P: SPHParams, out: Forces,
                 nbrs: Neighbours | None = None, timers: Timers = OFF) -> None:
        nb, g = nbrs, nbrs.grid
        if self.p_rho2.shape[0] != x.shape[0]:
            self.p_rho2 = np.empty(x.shape[0])
        if self.ab.shape[0] != nb.xb.shape[0]:
            self.ab = np.zeros(nb.xb.shape[0])
        with timers.section("density"):
            density(x, nb.cell_start, nb.xb, nb.cell_start_b, nb.inv, g.ncx, g.ncy, P.m, P.mb, P.h, out.rho)
        with timers.section("pressure"):
            pressure(out.rho, P.rho0, P.B, P.gamma, out.p, self.p_rho2)
            wall_pressure(nb.xb, x, out.rho, out.p, nb.cell_start, nb.inv, g.ncx, g.ncy, P.h,
                          P.gravity[0], P.gravity[1], P.rho0, P.B, P.gamma, self.ab)
        with timers.section("pressure_forces"):
            if self.fuses_viscosity:
                pressure_viscosity(x, v, out.rho, self.p_rho2, nb.cell_start, nb.xb, self.ab, nb.cell_start_b,
                                   nb.inv, g.ncx, g.ncy, P.m, P.mb, P.h, P.alpha, P.c0, P.no_slip, out.f, out.a_visc)
            else:
                pressure_force(x, self.p_rho2, nb.cell_start, nb.xb, self.ab, nb.cell_start_b, nb.inv,
                               g.ncx, g.ncy, P.m, P.mb, P.h, out.f)
