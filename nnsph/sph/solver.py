"""WCSPH time loop: parameters, state, the shared step, and the injected pressure force.

A step is: neighbour search -> pressure model (density, pressure, pressure force) ->
artificial viscosity -> semi-implicit Euler with collision enforcement -> health checks.
The pressure model is a callable passed in, so the neural model (nnsph.neural) runs the very
same step with only that function swapped.
"""

from __future__ import annotations

import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from nnsph.scene.config import Scene, fluid_block_points
from nnsph.sph import boundary as bnd
from nnsph.sph.density import density
from nnsph.sph.eos import pressure
from nnsph.sph.forces import pressure_force, pressure_viscosity, viscosity, wall_pressure
from nnsph.sph.integrator import advance, health
from nnsph.sph.neighbours import CellGrid, gather_int, gather_rows, sort_by_cell


@dataclass(frozen=True)
class SPHParams:
    """Physical and numerical parameters of one run (length units, seconds, mass units)."""

    dx: float          # cell size = particle spacing at rest
    h: float           # smoothing length (= dx); kernel support 2h
    m: float           # fluid particle mass, calibrated so the rest lattice sums to rho0
    mb: float          # boundary particle mass (same lattice, same mass)
    rho0: float
    gamma: float
    B: float           # Tait stiffness rho0 c0^2 / gamma
    c0: float          # numerical sound speed
    alpha: float       # artificial viscosity
    no_slip: bool      # viscosity against boundary particles
    gravity: tuple[float, float]
    dt: float
    cfl: float
    width: float       # domain extent, length units
    height: float

    @staticmethod
    def from_scene(scene: Scene) -> "SPHParams":
        dx = scene.dx
        m = bnd.particle_mass(scene.physics.rest_density, scene.h, dx)
        nx, ny = scene.shape
        return SPHParams(
            dx=dx, h=scene.h, m=m, mb=m, rho0=scene.physics.rest_density, gamma=scene.physics.gamma,
            B=scene.stiffness(), c0=scene.sound_speed(), alpha=scene.physics.viscosity,
            no_slip=scene.physics.boundary == "no_slip", gravity=tuple(scene.physics.gravity),
            dt=scene.time_step(), cfl=scene.time.cfl, width=nx * dx, height=ny * dx,
        )

    @property
    def max_speed(self) -> float:
        """Fastest particle speed the CFL condition admits: cfl h / dt."""
        return self.cfl * self.h / self.dt


class Timers:
    """Per-operation time accumulators (ms); a no-op unless enabled. `clock`: wall clock by
    default, or e.g. time.process_time (CPU time of this process, as thesis Table 6.1).
    `only`: the section names to time (default all); the others are no-ops, and a pressure
    model whose per-operation sections are all off may run its fused path (one call)."""

    def __init__(self, enabled: bool = False, clock: Callable[[], float] = time.perf_counter,
                 only: frozenset[str] | set[str] | None = None):
        self.enabled = enabled
        self.clock = clock
        self.only = None if only is None else frozenset(only)
        self.total: dict[str, float] = {}
        self.steps = 0

    def wants(self, name: str) -> bool:
        """Whether section `name` is timed."""
        return self.enabled and (self.only is None or name in self.only)

    def section(self, name: str):
        return _Section(self, name) if self.wants(name) else nullcontext()

    def per_step_ms(self) -> dict[str, float]:
        return {k: 1e3 * v / max(self.steps, 1) for k, v in self.total.items()}


class _Section:
    __slots__ = ("t", "name", "t0")

    def __init__(self, t: Timers, name: str):
        self.t, self.name = t, name

    def __enter__(self):
        self.t0 = self.t.clock()

    def __exit__(self, *exc):
        self.t.total[self.name] = self.t.total.get(self.name, 0.0) + self.t.clock() - self.t0


class PressureModel(Protocol):
    """Fills rho_out[n], p_out[n] and the pressure force f_out[n, 2] for the fluid in `sim`.

    A model whose `fuses_viscosity` is True also fills the viscous acceleration a_out[n, 2]
    (the same artificial-viscosity terms, computed in its own neighbour pass); otherwise the
    step computes viscosity itself and a_out is left alone.
    """

    name: str
    fuses_viscosity: bool

    def __call__(self, sim: "Simulation", rho_out: np.ndarray, p_out: np.ndarray, f_out: np.ndarray,
                 a_out: np.ndarray) -> None: ...


class WCSPHPressure:
    """Reference pressure force: SPH density summation, Tait EOS, symmetric pressure force.

    The pressure force and the artificial viscosity share one neighbour pass
    (`pressure_viscosity`); `fuse=False` runs them as two passes (same result, for tests).
    """

    name = "wcsph"

    def __init__(self, fuse: bool = True):
        self.fuses_viscosity = fuse

    def __call__(self, sim, rho_out, p_out, f_out, a_out):
        P, nb = sim.params, sim.nbrs
        with sim.timers.section("density"):
            density(sim.x, nb.cell_start, sim.xb, nb.cell_start_b, nb.inv, nb.grid.ncx, nb.grid.ncy,
                    P.m, P.mb, P.h, rho_out)
        with sim.timers.section("pressure"):
            pressure(rho_out, P.rho0, P.B, P.gamma, p_out, sim.p_rho2)
            wall_pressure(sim.xb, sim.x, rho_out, p_out, nb.cell_start, nb.inv, nb.grid.ncx, nb.grid.ncy, P.h,
                          P.gravity[0], P.gravity[1], P.rho0, P.B, P.gamma, sim.ab)
        with sim.timers.section("pressure_forces"):
            if self.fuses_viscosity:
                pressure_viscosity(sim.x, sim.v, rho_out, sim.p_rho2, nb.cell_start, sim.xb, sim.ab, nb.cell_start_b, nb.inv,
                                   nb.grid.ncx, nb.grid.ncy, P.m, P.mb, P.h, P.alpha, P.c0, P.no_slip,
                                   f_out, a_out)
            else:
                pressure_force(sim.x, sim.p_rho2, nb.cell_start, sim.xb, sim.ab, nb.cell_start_b, nb.inv,
                               nb.grid.ncx, nb.grid.ncy, P.m, P.mb, P.h, f_out)


@dataclass
class Neighbours:
    """Cell-list workspace: fluid cells rebuilt every step, boundary cells built once."""

    grid: CellGrid
    inv: float
    cell_start: np.ndarray
    cell_start_b: np.ndarray
    cell_of: np.ndarray
    order: np.ndarray


class SimulationError(RuntimeError):
    """A run stopped by a failed health check; `.step` and `.check` say where and which."""

    def __init__(self, message: str, step: int, check: str):
        super().__init__(message)
        self.step, self.check = step, check


@dataclass
class Simulation:
    """Mutable state of one run. Fluid arrays are kept sorted by search cell; `ids` maps
    sorted slots back to the particle's original index (the order in the output files)."""

    scene: Scene
    params: SPHParams
    pressure_model: PressureModel
    x: np.ndarray            # [n, 2] fluid positions (sorted)
    v: np.ndarray            # [n, 2]
    ids: np.ndarray          # [n] original index of each sorted slot
    xb: np.ndarray           # [nb, 2] boundary particles (sorted by cell)
    ab: np.ndarray           # [nb] p_b / rho_b^2 of the boundary particles (WCSPH wall pressure)
    solid: np.ndarray        # [nx, ny] bool
    nbrs: Neighbours
    t: float = 0.0
    step_count: int = 0
    n_clipped: int = 0
    timers: Timers = field(default_factory=Timers)
    # per-step buffers, allocated once
    rho: np.ndarray = None
    p: np.ndarray = None
    p_rho2: np.ndarray = None
    f_p: np.ndarray = None
    a_visc: np.ndarray = None
    _x2: np.ndarray = None
    _v2: np.ndarray = None
    _ids2: np.ndarray = None
    _clipped: np.ndarray = None

    @property
    def n_fluid(self) -> int:
        return self.x.shape[0]

    # ------------------------------------------------------------------ step
    def neighbour_search(self) -> None:
        """Counting-sort the fluid into search cells and permute the state arrays to match."""
        nb = self.nbrs
        sort_by_cell(self.x, nb.inv, nb.grid.ncx, nb.grid.ncy, nb.cell_of, nb.cell_start, nb.order)
        gather_rows(self.x, nb.order, self._x2)
        gather_rows(self.v, nb.order, self._v2)
        gather_int(self.ids, nb.order, self._ids2)
        self.x, self._x2 = self._x2, self.x
        self.v, self._v2 = self._v2, self.v
        self.ids, self._ids2 = self._ids2, self.ids

    def forces(self) -> None:
        """Pressure model + viscosity for the current state (fills rho, p, f_p, a_visc)."""
        P, nb = self.params, self.nbrs
        with self.timers.section("pressure_model"):  # the whole call, for Timers(only=...) runs
            self.pressure_model(self, self.rho, self.p, self.f_p, self.a_visc)
        if self.pressure_model.fuses_viscosity:
            return
        with self.timers.section("viscosity"):
            viscosity(self.x, self.v, self.rho, nb.cell_start, self.xb, nb.cell_start_b, nb.inv,
                      nb.grid.ncx, nb.grid.ncy, P.m, P.mb, P.h, P.alpha, P.c0, P.no_slip, self.a_visc)

    def integrate(self) -> None:
        P = self.params
        with self.timers.section("integration"):
            advance(self.x, self.v, self.f_p, self.a_visc, 1.0 / P.m, P.gravity, P.dt, self.solid,
                    1.0 / P.dx, self._clipped)
        self.t += P.dt
        self.step_count += 1
        self.timers.steps += 1

    def check(self) -> None:
        """Stop with a diagnostic on NaN, a CFL violation or a particle outside the domain."""
        P = self.params
        n_nan, vmax, n_out, first = health(self.x, self.v, P.width, P.height)
        where = f"at step {self.step_count} (t = {self.t:.4f} s)"
        if n_nan:
            raise SimulationError(f"NaN check failed {where}: {n_nan} particle(s) have NaN position or "
                                  f"velocity (first: particle {int(self.ids[first])})", self.step_count, "nan")
        if vmax > P.max_speed:
            raise SimulationError(f"CFL check failed {where}: max speed {vmax:.3g} exceeds cfl h / dt = "
                                  f"{P.max_speed:.3g}; reduce dt or check the scene", self.step_count, "cfl")
        if n_out:
            raise SimulationError(f"domain check failed {where}: {n_out} particle(s) left the domain "
                                  f"(first: particle {int(self.ids[first])})", self.step_count, "escaped")

    def prepare(self) -> None:
        """Neighbour search and forces for the current state (what a recorded frame shows)."""
        with self.timers.section("neighbours"):
            self.neighbour_search()
        self.forces()

    def step(self) -> None:
        """Advance one time step dt (prepare, then integrate, then check)."""
        self.prepare()
        self.integrate()
        self.check()

    # ------------------------------------------------------------------ output order
    def unsorted(self, a: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write sorted per-particle array `a` into `out` in original particle order."""
        out[self.ids] = a
        return out


def hydrostatic_heights(z: np.ndarray, H: float, rho0: float, g: float, B: float, gamma: float) -> np.ndarray:
    """Heights z' above the block's floor of particles seeded at z in a block of height H,
    compressed so the density follows hydrostatic Tait: rho(d) = rho0 (1 + rho0 g d / B)^(1/gamma).

    Mass conservation per column: dz' = (rho0 / rho(d)) dz, integrated from the floor up.
    """
    s = np.linspace(0.0, H, 2049)
    ratio = (1.0 + rho0 * g * (H - s) / B) ** (-1.0 / gamma)        # rho0 / rho at height s
    zc = np.concatenate([[0.0], np.cumsum(0.5 * (ratio[1:] + ratio[:-1]) * np.diff(s))])
    return np.interp(z, s, zc)


def initial_fluid(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Seed positions [n, 2] (length units) and velocities of all fluid blocks, one per cell."""
    xs, vs = [], []
    for k, b in enumerate(scene.fluid):
        pts = fluid_block_points(b) * scene.dx
        if b.hydrostatic:
            gx, gy = scene.physics.gravity
            if gx != 0.0 or gy >= 0.0:
                raise ValueError(f"fluid[{k}].hydrostatic needs gravity along -y, got {list(scene.physics.gravity)}")
            y0, H = b.min[1] * scene.dx, (b.max[1] - b.min[1]) * scene.dx
            pts[:, 1] = y0 + hydrostatic_heights(pts[:, 1] - y0, H, scene.physics.rest_density, -gy,
                                                 scene.stiffness(), scene.physics.gamma)
        xs.append(pts)
        vs.append(np.tile(np.asarray(b.velocity, dtype=np.float64), (len(pts), 1)))
    x = np.concatenate(xs)
    # overlapping blocks seed the same cell centre twice: keep one particle per cell
    _, keep = np.unique(np.round(x / scene.dx, 6), axis=0, return_index=True)
    keep.sort()
    return np.ascontiguousarray(x[keep]), np.ascontiguousarray(np.concatenate(vs)[keep])


def make_simulation(scene: Scene, pressure_model: PressureModel | None = None,
                    x0: np.ndarray | None = None, v0: np.ndarray | None = None,
                    timers: Timers | None = None) -> Simulation:
    """Build a ready-to-step simulation (WCSPH pressure unless another model is given)."""
    P = SPHParams.from_scene(scene)
    x, v = initial_fluid(scene) if x0 is None else (np.array(x0, np.float64), np.array(v0, np.float64))
    solid = scene.solid_mask()
    grid = CellGrid.for_domain(P.width, P.height, P.h)
    xb = bnd.boundary_particles(solid, P.dx)
    # sort boundary particles once, by the same search grid
    nbn = len(xb)
    cell_of_b = np.empty(nbn, np.int64)
    cell_start_b = np.zeros(grid.n_cells + 1, np.int64)
    order_b = np.empty(nbn, np.int64)
    sort_by_cell(xb, 1.0 / grid.size, grid.ncx, grid.ncy, cell_of_b, cell_start_b, order_b)
    xb = np.ascontiguousarray(xb[order_b])
    n = len(x)
    nbrs = Neighbours(grid=grid, inv=1.0 / grid.size, cell_start=np.zeros(grid.n_cells + 1, np.int64),
                      cell_start_b=cell_start_b, cell_of=np.empty(n, np.int64), order=np.empty(n, np.int64))
    return Simulation(
        scene=scene, params=P, pressure_model=pressure_model or WCSPHPressure(), x=x, v=v,
        ids=np.arange(n, dtype=np.int64), xb=xb, ab=np.zeros(len(xb)), solid=solid, nbrs=nbrs, timers=timers or Timers(),
        rho=np.empty(n), p=np.empty(n), p_rho2=np.empty(n), f_p=np.empty((n, 2)), a_visc=np.empty((n, 2)),
        _x2=np.empty((n, 2)), _v2=np.empty((n, 2)), _ids2=np.empty(n, np.int64), _clipped=np.zeros(n, np.int8),
    )
