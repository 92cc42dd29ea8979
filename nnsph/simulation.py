"""The shared time step: one run's state, and the step every solver runs with its pressure model
injected (`nnsph.pressure.base.PressureModel`).

A step is: neighbour search -> pressure model (density, pressure, pressure force) ->
viscosity -> semi-implicit Euler with collision enforcement -> health checks.
WCSPH and every learned model run this same step; a comparison differs only in the model.

The viscosity is WCSPH's artificial viscosity (a neighbour pass, `nnsph.sph.forces.viscosity`)
for WCSPH and for a model step with ``physics.model_viscosity = "sph"``, and otherwise the
grid viscosity (`nnsph.grid.viscosity`). A step whose pressure model needs no neighbours and
whose viscosity is the grid's runs no neighbour search at all: the fluid then stays in its
initial order, and walls enter only through the flag grid (the pressure model's, the
viscosity's no-slip ghosts and the collision enforcement).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nnsph.grid.viscosity import GridViscosity, monaghan_kinematic_viscosity
from nnsph.pressure.base import Forces, PressureModel
from nnsph.pressure.wcsph import WCSPHPressure
from nnsph.scene.config import Scene
from nnsph.scene.seeding import initial_fluid
from nnsph.solver import Frame, Solver, SolverError
from nnsph.sph.boundary import boundary_particles
from nnsph.sph.forces import viscosity
from nnsph.sph.integrator import advance, health, non_finite_forces
from nnsph.sph.neighbours import Neighbours, gather_int, gather_rows
from nnsph.sph.params import SPHParams
from nnsph.util.timers import Timers


SimulationError = SolverError  # a failed health check of the time step (`nnsph.solver.SolverError`)


@dataclass
class Simulation:
    """Mutable state of one run. Fluid arrays are kept sorted by search cell; `ids` maps
    sorted slots back to the particle's original index (the order in the output files).

    `forces` holds the pressure model's outputs for the current state after `prepare`;
    `n_clipped` counts particle-steps where collision enforcement clamped a velocity.
    """

    scene: Scene
    params: SPHParams
    pressure_model: PressureModel
    x: np.ndarray            # [n, 2] fluid positions (sorted)
    v: np.ndarray            # [n, 2]
    ids: np.ndarray          # [n] original index of each sorted slot
    solid: np.ndarray        # [nx, ny] bool
    nbrs: Neighbours
    forces: Forces
    grid_viscosity: GridViscosity | None = None  # None: WCSPH's artificial viscosity
    t: float = 0.0
    step_count: int = 0
    n_clipped: int = 0
    timers: Timers = field(default_factory=Timers)
    # per-step buffers, allocated once
    _x2: np.ndarray = None
    _v2: np.ndarray = None
    _ids2: np.ndarray = None
    _clipped: np.ndarray = None

    @property
    def n_fluid(self) -> int:
        return self.x.shape[0]

    @property
    def xb(self) -> np.ndarray:
        """[nb, 2] boundary particles (sorted by search cell)."""
        return self.nbrs.xb

    @property
    def rho(self) -> np.ndarray:
        return self.forces.rho

    @property
    def p(self) -> np.ndarray:
        return self.forces.p

    @property
    def f_p(self) -> np.ndarray:
        return self.forces.f

    @property
    def a_visc(self) -> np.ndarray:
        return self.forces.a_visc

    @property
    def searches_neighbours(self) -> bool:
        """Whether a step runs the neighbour search (for the pressure model or the viscosity)."""
        return self.pressure_model.needs_neighbours or self.grid_viscosity is None

    # ------------------------------------------------------------------ step
    def neighbour_search(self) -> None:
        """Counting-sort the fluid into search cells and permute the state arrays to match."""
        nb = self.nbrs
        nb.sort(self.x)
        gather_rows(self.x, nb.order, self._x2)
        gather_rows(self.v, nb.order, self._v2)
        gather_int(self.ids, nb.order, self._ids2)
        self.x, self._x2 = self._x2, self.x
        self.v, self._v2 = self._v2, self.v
        self.ids, self._ids2 = self._ids2, self.ids

    def compute_forces(self) -> None:
        """Pressure model + viscosity for the current state (fills `forces`)."""
        P, nb, model, out = self.params, self.nbrs, self.pressure_model, self.forces
        with self.timers.section("pressure_model"):  # the whole call, for Timers(only=...) runs
            model(self.x, self.v, P, out, nb if model.needs_neighbours else None, self.timers)
        if model.fuses_viscosity:
            return
        if self.grid_viscosity is not None:
            self.grid_viscosity(self.x, self.v, out.a_visc, self.timers)
            return
        with self.timers.section("viscosity"):
            viscosity(self.x, self.v, out.rho, nb.cell_start, nb.xb, nb.cell_start_b, nb.inv,
                      nb.grid.ncx, nb.grid.ncy, P.m, P.mb, P.h, P.alpha, P.c0, P.no_slip, out.a_visc)

    def integrate(self) -> None:
        """Semi-implicit Euler with collision enforcement from the current forces; counts clamps."""
        P = self.params
        with self.timers.section("integration"):
            self.n_clipped += advance(self.x, self.v, self.forces.f, self.forces.a_visc, 1.0 / P.m, P.gravity,
                                      P.dt, self.solid, 1.0 / P.dx, self._clipped)
        self.t += P.dt
        self.step_count += 1
        self.timers.steps += 1

    FORCE_FIELDS = ("density", "pressure", "pressure force", "viscous acceleration")

    def check_forces(self, step: int | None = None) -> None:
        """Stop with a diagnostic naming the field, the step and the particle if the pressure
        model's outputs (`forces`, computed at the start of `step`, default the current one)
        hold a NaN or inf."""
        fo = self.forces
        n_bad, k, first = non_finite_forces(fo.rho, fo.p, fo.f, fo.a_visc)
        if n_bad:
            step = self.step_count if step is None else step
            value = (fo.rho, fo.p, fo.f, fo.a_visc)[k][first]
            raise SimulationError(f"NaN check failed at step {step} (t = {step * self.params.dt:.4f} s): non-finite "
                                  f"{self.FORCE_FIELDS[k]} ({value}) at particle {int(self.ids[first])}, "
                                  f"{n_bad} particle(s) in all", step, "nan")

    def check(self) -> None:
        """Stop with a diagnostic on NaN or inf in the forces (of the state before the step) or the
        state, a CFL violation or a particle outside the domain."""
        self.check_forces(self.step_count - 1)
        P = self.params
        n_nan, vmax, n_out, first = health(self.x, self.v, P.width, P.height)
        where = f"at step {self.step_count} (t = {self.t:.4f} s)"
        if n_nan:
            field, value = ("position", self.x[first]) if not np.isfinite(self.x[first]).all() else \
                ("velocity", self.v[first])
            raise SimulationError(f"NaN check failed {where}: non-finite {field} ({value}) at particle "
                                  f"{int(self.ids[first])}, {n_nan} particle(s) in all", self.step_count, "nan")
        if vmax > P.max_speed:
            raise SimulationError(f"CFL check failed {where}: max speed {vmax:.3g} exceeds cfl h / dt = "
                                  f"{P.max_speed:.3g}; reduce dt or check the scene", self.step_count, "cfl")
        if n_out:
            raise SimulationError(f"domain check failed {where}: {n_out} particle(s) left the domain "
                                  f"(first: particle {int(self.ids[first])})", self.step_count, "escaped")

    def prepare(self) -> None:
        """Neighbour search (where the step needs one) and forces for the current state (what a
        recorded frame shows)."""
        if self.searches_neighbours:
            with self.timers.section("neighbours"):
                self.neighbour_search()
        self.compute_forces()

    def step(self) -> None:
        """Advance one time step dt (prepare, then integrate, then check); timer section "step"."""
        with self.timers.section("step"):
            self.prepare()
            self.integrate()
            self.check()

    # ------------------------------------------------------------------ output order
    def unsorted(self, a: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write sorted per-particle array `a` into `out` in original particle order."""
        out[self.ids] = a
        return out


def make_simulation(scene: Scene, pressure_model: PressureModel | None = None,
                    x0: np.ndarray | None = None, v0: np.ndarray | None = None,
                    timers: Timers | None = None, params: SPHParams | None = None) -> Simulation:
    """Build a ready-to-step simulation (WCSPH pressure unless another model is given; the
    viscosity as the module docstring says)."""
    P = params or SPHParams.from_scene(scene)
    pressure_model = pressure_model or WCSPHPressure()
    x, v = initial_fluid(scene) if x0 is None else (np.array(x0, np.float64), np.array(v0, np.float64))
    solid = scene.solid_mask()
    n = len(x)
    nbrs = Neighbours.build(boundary_particles(solid, P.dx), P.width, P.height, P.h, n)
    grid_visc = None
    if not pressure_model.needs_neighbours and scene.physics.model_viscosity == "grid":
        grid_visc = GridViscosity(solid, P.dx, P.h, P.m, monaghan_kinematic_viscosity(P.alpha, P.h, P.c0), P.no_slip,
                                  P.dt)
    return Simulation(
        scene=scene, params=P, pressure_model=pressure_model, x=x, v=v,
        ids=np.arange(n, dtype=np.int64), solid=solid, nbrs=nbrs, forces=Forces.empty(n), timers=timers or Timers(),
        grid_viscosity=grid_visc,
        _x2=np.empty((n, 2)), _v2=np.empty((n, 2)), _ids2=np.empty(n, np.int64), _clipped=np.zeros(n, np.int8),
    )


class ParticleSolver(Solver):
    """WCSPH's time step with a pressure model (WCSPH's own by default) as a `nnsph.solver.Solver`.

    The state at a frame is the state after `Simulation.prepare`: neighbours and forces of the
    current positions, so a recorded frame shows the pressure force the next step uses.
    ``advance(t)`` steps (integrate, check, prepare) until the time is within dt / 2 of t;
    ``frame()`` checks the forces and copies the sorted state into the original particle order.
    """

    reports_force = True

    def __init__(self, scene: Scene, pressure_model: PressureModel | None = None,
                 initial: tuple[np.ndarray, np.ndarray] | None = None, timers: Timers | None = None,
                 params: SPHParams | None = None):
        self.sim = make_simulation(scene, pressure_model, *(initial or (None, None)), timers=timers, params=params)
        model = self.sim.pressure_model
        super().__init__(source=model.source, notes=model.notes, timers=self.sim.timers)
        self.name = model.name
        self.pressure_model = model
        n = self.n_fluid = self.sim.n_fluid
        self.boundary = self.sim.xb
        self.dt = self.sim.params.dt
        self._x, self._v, self._f = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2))
        self._rho, self._p = np.zeros(n), np.zeros(n)
        self.sim.prepare()

    @property
    def time(self) -> float:
        return self.sim.t

    @property
    def state(self) -> Simulation:
        return self.sim

    def advance(self, t: float) -> None:
        sim = self.sim
        while sim.t < t - 0.5 * sim.params.dt:
            sim.integrate()
            sim.check()
            sim.prepare()

    def frame(self) -> Frame:
        sim = self.sim
        sim.check_forces()  # a recorded frame never shows a non-finite force
        ids = sim.ids
        self._x[ids] = sim.x
        self._v[ids] = sim.v
        self._f[ids] = sim.f_p
        self._rho[ids] = sim.rho
        self._p[ids] = sim.p
        return Frame(self._x, self._v, self._f, self._rho, self._p)

    def counters(self) -> dict:
        return {"steps": self.sim.step_count, "n_clipped": self.sim.n_clipped}

    def attrs(self) -> dict:
        return {"particle_mass": self.sim.params.m, "rest_density": self.sim.params.rho0}

    @property
    def cells_per_call(self) -> float | None:
        return self.pressure_model.cells_per_call
