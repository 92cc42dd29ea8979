"""`APICSolver`: the APIC grid fluid as a `nnsph.solver.Solver`, frames at the scene's fps.

State in cell units inside (`step.Workspace`), length units outside: x = dx X, v = dx V.
`frame()` reports rho = rho0 phi(x) (the particles' volume fraction with the solids' share,
interpolated at x) and the interpolated grid pressure of the last sub-step,
p = rho0 dx^2 q / dt (WCSPH's units, mass / s^2 in 2D).
"""

from __future__ import annotations

import math
from typing import Literal

import numba
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from nnsph.apic import advection, projection, step, transfer
from nnsph.grid.viscosity import monaghan_kinematic_viscosity
from nnsph.scene.config import Scene
from nnsph.scene.seeding import initial_fluid
from nnsph.solver import Frame, Solver, SolverError
from nnsph.sph.boundary import boundary_particles
from nnsph.sph.params import SPHParams
from nnsph.util.timers import Timers

MAX_SUBSTEPS = 1000   # per frame; more is a blow-up
BLOWUP_SPEED = 50.0   # cells per frame: a particle faster than this is a blow-up


class APICOptions(BaseModel):
    """Options of the APIC solver (defaults: the configuration docs/apic.md measures)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    transfer: Literal["apic", "flip", "pic"] = "apic"
    flip_ratio: float = Field(0.95, ge=0.0, le=1.0, description="FLIP share of the FLIP/PIC blend")
    cfl: float = Field(1.0, gt=0.0, le=4.0, description="cells a particle may move per sub-step")
    volume: Literal["off", "one_sided", "two_sided", "idp"] = "two_sided"
    kappa: float = Field(0.5, ge=0.0, le=2.0, description="share of the volume error removed per sub-step")
    shift: float = Field(0.5, ge=0.0, le=2.0, description="position shift per unit over-density gradient [cells^2]")
    shift_passes: int = Field(2, ge=0, le=8)
    under: float = Field(0.25, ge=0.0, le=1.0, description="weight of an under-full interior cell (two_sided)")
    anti_clumping: bool = True
    no_slip: bool | None = Field(None, description="viscosity against the walls; None: the scene's physics.boundary")
    viscosity: float | None = Field(None, ge=0.0, le=1e6,
                                    description="kinematic viscosity [length^2/s]; None: WCSPH's alpha h c0 / 8")
    pressure_solver: Literal["auto", "mic0", "mgpcg"] = Field(
        "auto", description="projection solver: MIC(0)-PCG, multigrid-PCG, or auto (by fluid cells, measured)")
    tolerance: float = Field(1e-8, gt=0.0, le=1e-2, description="PCG relative residual (max norm)")
    max_iterations: int = Field(2000, ge=10, le=100_000)


class APICSolver(Solver):
    name = "apic"
    reports_force = False

    def __init__(self, scene: Scene, initial: tuple[np.ndarray, np.ndarray] | None = None,
                 options: APICOptions = APICOptions(), timers: Timers | None = None):
        super().__init__(source=f"apic ({options.transfer}, volume {options.volume})", timers=timers)
        self.scene, self.options = scene, options
        P = SPHParams.from_scene(scene)
        self.params = P
        x0, v0 = initial_fluid(scene) if initial is None else initial
        x0 = np.asarray(x0, np.float64)
        v0 = np.asarray(v0, np.float64)
        if x0.ndim != 2 or x0.shape[1] != 2 or v0.shape != x0.shape:
            raise ValueError(f"initial: x0 and v0 must both be [n, 2], got {x0.shape} and {v0.shape}")
        self.dx = scene.dx
        solid = scene.solid_mask()
        self.boundary = boundary_particles(solid, P.dx)
        self.ws = step.Workspace(solid, x0 / self.dx, v0 / self.dx)
        self.n_fluid = len(x0)
        self.g = np.asarray(P.gravity, np.float64) / self.dx
        nu = options.viscosity if options.viscosity is not None else monaghan_kinematic_viscosity(P.alpha, P.h, P.c0)
        self.nu_cells = nu / self.dx ** 2
        self.mode = transfer.TRANSFERS[options.transfer]
        self.no_slip = P.no_slip if options.no_slip is None else options.no_slip
        self.frame_dt = 1.0 / scene.time.fps
        self.dt = self.frame_dt  # nominal: one sub-step per frame at rest
        self.time = 0.0
        self.steps = 0
        self.n_clipped = 0
        self.close_pairs = 0
        self.last_dt = self.frame_dt
        self._q_valid = False
        self._x = np.empty((self.n_fluid, 2))
        self._v = np.empty((self.n_fluid, 2))
        self._f = np.zeros((self.n_fluid, 2))
        self.notes.append(f"grid {scene.shape[0]} x {scene.shape[1]} cells, nu = {nu:.3g} length^2/s, "
                          f"{options.transfer}, volume {options.volume}")
        self._check(0)

    # ---------------------------------------------------------------- contract
    def frame(self) -> Frame:
        ws, dx = self.ws, self.dx
        np.multiply(ws.X, dx, out=self._x)
        np.multiply(ws.V, dx, out=self._v)
        transfer.splat_weights(ws.X, ws.phi, ws.pphi, numba.get_num_threads())
        np.add(ws.phi, ws.phi_solid, out=ws.phi_all)
        transfer.interp_cells(ws.phi_all, ws.X, ws.rho)
        ws.rho *= self.params.rho0
        if self._q_valid:
            projection.pressure_field(ws.flags, ws.phi_q, ws.q, ws.q_ext)
            transfer.interp_cells(ws.q_ext, ws.X, ws.pp)
            ws.pp *= self.params.rho0 * dx * dx / self.last_dt
        else:
            ws.pp.fill(0.0)
        return Frame(self._x, self._v, self._f, ws.rho, ws.pp)

    def advance(self, t: float) -> None:
        remaining = t - self.time
        if not remaining > 0.0:
            raise ValueError(f"advance({t}): t must exceed the current time {self.time}")
        ws, opt = self.ws, self.options
        gmag = float(np.hypot(*self.g))
        cur, k = self.time, 0
        while cur < t:
            remaining = t - cur
            _, vmax, _ = advection.health(ws.X, ws.V)
            speed = vmax + gmag * min(remaining, self.frame_dt)
            n = max(1, math.ceil(remaining * speed / opt.cfl - 1e-9))
            dt = remaining / n
            with self.timers.section("step"):
                self.n_clipped += step.substep(ws, dt, self.g, self.nu_cells, self.no_slip, opt, self.mode,
                                               opt.tolerance, opt.max_iterations, self.timers)
            cur = t if n == 1 else cur + dt
            self.steps += 1
            self.timers.steps += 1
            k += 1
            self.last_dt = dt
            self._q_valid = True
            self._check(self.steps)
            if ws.pcg_iterations < 0:
                raise SolverError(f"projection failed at step {self.steps}: PCG residual {ws.pcg_residual:.3g} "
                                  f"after {opt.max_iterations} iterations", self.steps, "projection")
            if k > MAX_SUBSTEPS:
                raise SolverError(f"blow-up at step {self.steps}: more than {MAX_SUBSTEPS} sub-steps for one frame",
                                  self.steps, "blow-up")
        if opt.anti_clumping:
            pairs, n_out = step.anti_clump(ws, self.timers)
            self.close_pairs += pairs
            self.n_clipped += n_out
        self.time = t

    def counters(self) -> dict:
        return {"steps": self.steps, "n_clipped": self.n_clipped, "close_pairs": self.close_pairs,
                "pcg_iterations": self.ws.pcg_iterations}

    # ---------------------------------------------------------------- checks
    def _check(self, k: int) -> None:
        n_bad, vmax, first = advection.health(self.ws.X, self.ws.V)
        if n_bad:
            raise SolverError(f"NaN check failed at step {k}: non-finite position or velocity at particle {first}, "
                              f"{n_bad} particle(s) in all", k, "nan")
        if vmax * self.frame_dt > BLOWUP_SPEED:
            raise SolverError(f"blow-up at step {k}: max speed {vmax * self.dx:.3g} moves "
                              f"{vmax * self.frame_dt:.3g} cells per frame (limit {BLOWUP_SPEED:g})", k, "blow-up")
