"""The oracle pressure model: WCSPH's exact forces through the neural model's grid round trip."""

from __future__ import annotations

import numpy as np

from nnsph.grid.features import GridWorkspace
from nnsph.grid.transfer import grid_to_particles
from nnsph.pressure.base import Forces, PressureModel
from nnsph.pressure.wcsph import WCSPHPressure
from nnsph.scene.config import Scene
from nnsph.util.timers import OFF

ORACLE = "oracle"  # the --model preset


class OraclePressure(PressureModel):
    """The exact ground-truth cell forces of the current state, through the neural step 4.

    WCSPH pressure forces (density, pressure and force as `WCSPHPressure`, into a scratch
    buffer) -> cell forces by reverse bilinear weights (the training targets, thesis 4.1.4) ->
    bilinear interpolation to the particles. out.rho, out.p are WCSPH's. A perfect per-cell
    network gives this run.
    """

    name = ORACLE
    needs_neighbours = True

    def __init__(self, scene: Scene):
        super().__init__()
        self.wcsph = WCSPHPressure(fuse=False)
        self.ws = GridWorkspace(scene.shape, scene.dx, scene.h)
        self.dx = scene.dx
        self.exact = Forces.empty(0)

    def __call__(self, x, v, P, out, nbrs=None, timers=OFF):
        if self.exact.f.shape != out.f.shape:
            self.exact = Forces(out.rho, out.p, np.zeros_like(out.f), out.a_visc)
        self.wcsph(x, v, P, self.exact, nbrs, timers)
        with timers.section("forces_to_grid"):
            f_grid = self.ws.forces_to_grid(x, self.exact.f)
        with timers.section("interpolation"):
            grid_to_particles(f_grid, self.dx, x, out.f)
