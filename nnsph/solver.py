"""The solver contract: what the one frame loop (`nnsph.run.simulate`) drives.

Every way of advancing a fluid is a `Solver`: WCSPH with any pressure model
(`nnsph.simulation.ParticleSolver`), the learned grid simulator (`nnsph.gridsim.solver`), the
APIC grid fluid (`nnsph.apic.solver`). A solver is built for one scene and one initial state
(by `nnsph.factory.build_solver`, which knows every solver by name or model folder) and owns
that run's state. The frame loop then does, for frames k = 0 .. F - 1 at t_k = k / fps::

    if k > 0:
        solver.advance(t_k)        # to frame k's time; raises SolverError on a failed check
    frame = solver.frame()         # the state at t_k, fluid particles in their original order
    ...                            # the loop's own health checks, then the frame is recorded

Contract, for n fluid particles:

- ``frame()`` -> `Frame`: x, v [n, 2] [length, length / s], f [n, 2] pressure force
  [mass length / s^2] (zeros for a solver without one: ``reports_force`` False), rho [n]
  density [mass / length^2], p [n] pressure [mass / s^2]. The arrays are the solver's own
  buffers, valid until the next ``advance``; the caller copies what it keeps.
- ``advance(t)`` moves the state to time t [s] (t > the current ``time``), in as many internal
  steps as the solver needs, allocating nothing per step. A solver's own health checks (NaN in
  a step, CFL, a blow-up) raise `SolverError` naming the check, the step and the value; the
  state is then the failed one, and the loop keeps the frames recorded before it.
- ``boundary`` [nb, 2]: the boundary particles written beside the fluid in every frame
  (static); ``dt`` [s]: the nominal internal step, recorded as the run's ``dt``.
- ``counters()`` -> dict of at least ``steps`` (internal steps taken) and ``n_clipped``
  (particle-steps where the solver moved a particle back out of a solid, so
  ``clamped_fraction`` = n_clipped / (n steps)); ``timers``: per-operation `Timers`.
- Reporting: ``name`` (tables, the trajectory's ``solver`` attribute), ``source`` (model file
  or preset), ``notes`` (remarks on how the solver fits the scene), ``cells_per_call`` (grid
  cells evaluated per network call, None where it does not apply).

Every solver gets the same checks from the frame loop (`check_frame`): a non-finite value in
a recorded field, a fluid frozen while gravity acts (every velocity exactly zero and no
position changed over a whole frame), and, for a solver that reports a pressure force, a force
identically zero over the fluid while gravity acts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nnsph.util.timers import Timers


class SolverError(RuntimeError):
    """A run stopped by a failed health check; `.step` and `.check` say where and which
    ("nan", "cfl", "escaped", "blow-up", "frozen", "zero-force", ...)."""

    def __init__(self, message: str, step: int, check: str):
        super().__init__(message)
        self.step, self.check = step, check


@dataclass(frozen=True, eq=False)
class Frame:
    """One recorded state of n fluid particles in their original order (see the module
    docstring for units); views of the solver's buffers."""

    x: np.ndarray
    v: np.ndarray
    f: np.ndarray
    rho: np.ndarray
    p: np.ndarray


class Solver:
    """Base of every solver (the contract is the module docstring)."""

    name: str = "solver"
    reports_force: bool = False

    def __init__(self, source: str | None = None, notes: list[str] | None = None, timers: Timers | None = None):
        self.source = source or self.name
        self.notes: list[str] = list(notes or [])
        self.timers = timers or Timers()

    # -- the contract
    n_fluid: int
    boundary: np.ndarray
    dt: float
    time: float

    def frame(self) -> Frame:
        raise NotImplementedError

    def advance(self, t: float) -> None:
        raise NotImplementedError

    def counters(self) -> dict:
        raise NotImplementedError

    @property
    def cells_per_call(self) -> float | None:
        return None

    @property
    def state(self):
        """The solver's own state object, handed to a frame loop's ``on_frame`` callback (the
        `nnsph.simulation.Simulation` of a particle solver; the solver itself by default)."""
        return self

    def attrs(self) -> dict:
        """Trajectory attributes the solver sets itself (e.g. its particle mass and rest
        density where they are not the scene's defaults); empty by default."""
        return {}
