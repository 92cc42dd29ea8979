"""The pressure-model contract: what the shared time step (`nnsph.simulation`) calls."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nnsph.sph.neighbours import Neighbours
from nnsph.sph.params import SPHParams
from nnsph.util.timers import OFF, Timers


@dataclass(frozen=True, eq=False)
class Forces:
    """Per-step outputs of a pressure model for n fluid particles, allocated once per run.

    rho [n] density [mass / length^2], p [n] pressure [mass / s^2], f [n, 2] pressure force
    [mass length / s^2], a_visc [n, 2] viscous acceleration [length / s^2].
    """

    rho: np.ndarray
    p: np.ndarray
    f: np.ndarray
    a_visc: np.ndarray

    @staticmethod
    def empty(n: int) -> "Forces":
        return Forces(np.empty(n), np.empty(n), np.empty((n, 2)), np.empty((n, 2)))


class PressureModel:
    """A pressure model: the one contract of every pressure force the time step can run.

    Call: ``model(x, v, P, out, nbrs, timers)`` fills ``out`` for the current state.

    - x [n, 2] fluid positions [length], v [n, 2] velocities [length / s], in the step's
      order (sorted by search cell); read-only for the model.
    - P: the run's `SPHParams` (built once per run).
    - out: `Forces`. The model fills out.rho, out.p and out.f; if ``fuses_viscosity`` it also
      fills out.a_visc (the artificial viscosity, in its own neighbour pass), otherwise the
      step computes the viscosity and the model leaves out.a_visc alone.
    - nbrs: the run's `Neighbours` (fluid cell list, boundary particles) if the model sets
      ``needs_neighbours``; None otherwise. A model that needs no neighbours never sees them.
    - timers: `Timers` for the model's own per-operation sections.

    A model is built once per run from the scene (and, for a learned one, its model file; see
    `nnsph.pressure.factory.pressure_model`) and owns its scratch buffers: allocated once,
    or on the first call for per-particle ones, and reused, so a call allocates nothing.

    Reporting attributes: ``name`` (tables, file attributes), ``source`` (model file path or
    preset name), ``notes`` (remarks on how the model fits the scene), ``cells_per_call``
    (mean number of grid cells evaluated per call, None where it does not apply).
    """

    name: str = "pressure"
    needs_neighbours: bool = False
    fuses_viscosity: bool = False

    def __init__(self, source: str | None = None, notes: list[str] | None = None):
        self.source = source or self.name
        self.notes: list[str] = list(notes or [])
        self.n_active_total = 0  # cells evaluated, summed over calls
        self.calls = 0

    def __call__(self, x: np.ndarray, v: np.ndarray, P: SPHParams, out: Forces,
                 nbrs: Neighbours | None = None, timers: Timers = OFF) -> None:
        raise NotImplementedError

    @property
    def cells_per_call(self) -> float | None:
        return self.n_active_total / self.calls if self.calls else None
