"""The learned grid simulator as a `nnsph.solver.Solver`: a scene's frames, one learned step at a time.

Frame k is the state at t = k / fps, after k * n learned steps (n = learned steps per frame,
`nnsph.gridsim.spec.check_scene`). Recorded velocities are the step-average velocities V;
densities are rho0, pressures and pressure forces 0 (the model has none). ``steps`` counts
learned steps and ``n_clipped`` the particles projected out of solids (so ``clamped_fraction``
is per particle and learned step). Timers: ``grid_state``, ``network``, ``advection``,
``corrector`` per learned step. After each step a non-finite position or velocity, or a speed
above `speed_limit`, stops the run (`SolverError`); the network's output is checked in the step.
"""

from __future__ import annotations

import numpy as np
import torch

from nnsph.gridsim.particles import max_speed
from nnsph.gridsim.spec import RUNTIME_OPTIONS, GridSimSpec, check_scene
from nnsph.gridsim.step import LearnedStep
from nnsph.models.inference import onnx_available
from nnsph.models.modelfile import LoadedModel
from nnsph.scene.config import Scene
from nnsph.scene.seeding import initial_fluid
from nnsph.solver import Frame, Solver, SolverError
from nnsph.sph.boundary import boundary_particles
from nnsph.sph.params import SPHParams
from nnsph.util.timers import Timers

GRIDSIM = "gridsim"
BLOW_UP_FACTOR = 5.0  # a speed above 5x the free fall over the domain height is a blown-up run
OPTIONS = (*RUNTIME_OPTIONS, "other_gravity", "engine")


def speed_limit(scene: Scene, v0: np.ndarray) -> float:
    """Largest plausible particle speed [length/s]: BLOW_UP_FACTOR x max(free-fall speed over the
    domain height sqrt(2 |g| H), the fastest initial speed, one cell per second). WCSPH's runs of
    the bundled scenes peak at 1.4-1.9x the free-fall speed (splash droplets)."""
    fall = np.sqrt(2.0 * np.linalg.norm(scene.g) * scene.shape[1] * scene.dx)
    return BLOW_UP_FACTOR * max(fall, max_speed(np.ascontiguousarray(v0).reshape(-1, 1, 2)), scene.dx)


class GridSimSolver(Solver):
    """A trained gridsim model (`LoadedModel` of kind "gridnet") fitted to `scene`
    (`ModelSpecError` if it does not fit). options: run-time spec changes for ablations
    (`RUNTIME_OPTIONS`: flip, cfl, corrector_iterations, ...), ``other_gravity`` (run a
    scene whose gravity differs from the training gravity), each recorded in ``notes``, and
    ``engine`` ("onnx", the default where ONNX Runtime is installed, or "torch": the network's
    forward pass, `nnsph.gridsim.step`)."""

    name = GRIDSIM

    def __init__(self, scene: Scene, loaded: LoadedModel, initial: tuple[np.ndarray, np.ndarray] | None = None,
                 options: dict | None = None, timers: Timers | None = None):
        super().__init__(source=str(loaded.path), notes=list(loaded.notes), timers=timers or Timers(enabled=False))
        options = dict(options or {})
        bad = sorted(set(options) - set(OPTIONS))
        if bad:
            raise ValueError(f"gridsim: unknown option(s) {', '.join(bad)}; options: {', '.join(OPTIONS)}")
        other_gravity = options.pop("other_gravity", False)
        engine = options.pop("engine", "onnx" if onnx_available() else "torch")
        if not isinstance(other_gravity, bool):
            raise ValueError(f"gridsim: other_gravity must be true or false, got {other_gravity!r}")
        spec = GridSimSpec.from_model(loaded)
        if options:
            spec = spec.with_runtime(**options)
            self.notes.append("run-time options " + ", ".join(f"{k}={v}" for k, v in sorted(options.items())))
        x0, v0 = initial if initial is not None else initial_fluid(scene)
        self.steps_per_frame = check_scene(spec, scene, v0, other_gravity)
        if other_gravity and not np.allclose(spec.gravity, scene.g):
            self.notes.append(f"gravity {list(scene.physics.gravity)} differs from the training gravity "
                              f"{list(spec.gravity)} (run with other_gravity=true)")
        self.spec, self.net = spec, loaded.net
        self.x = np.array(x0, dtype=np.float64)
        self.V = np.array(v0, dtype=np.float64)
        self.V_prev = self.V.copy()
        n = self.n_fluid = len(self.x)
        self.boundary = boundary_particles(scene.solid_mask(), scene.dx)
        self.dt = spec.step_seconds
        self.step = LearnedStep(spec, loaded.net, scene.solid_mask(), scene.g, n, engine)
        self.engine = engine
        self.v_limit = speed_limit(scene, self.V)
        self.dx = scene.dx
        self.steps = self.n_clipped = 0
        self._f, self._p = np.zeros((n, 2)), np.zeros(n)
        self._rho = np.full(n, SPHParams.from_scene(scene).rho0)

    @property
    def time(self) -> float:
        return self.steps * self.spec.step_seconds

    def frame(self) -> Frame:
        return Frame(self.x, self.V, self._f, self._rho, self._p)

    def advance(self, t: float) -> None:
        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # one small forward pass per step: more threads only add overhead
        try:
            while self.time < t - 0.5 * self.spec.step_seconds:
                self.n_clipped += self.step(self.x, self.V, self.V_prev, self.timers)
                self.steps += 1
                self.timers.steps = self.steps
                self._check()
        finally:
            torch.set_num_threads(threads)

    def _check(self) -> None:
        for name, a in (("position", self.x), ("velocity", self.V)):
            if not np.isfinite(a).all():
                first = int(np.flatnonzero(~np.isfinite(a).all(1))[0])
                raise SolverError(f"NaN check failed at learned step {self.steps} (t = {self.time:.4f} s): "
                                  f"non-finite {name} ({a[first]}) at particle {first}", self.steps, "nan")
        v_max = max_speed(self.V.reshape(-1, 1, 2))
        if v_max > self.v_limit:
            raise SolverError(f"blow-up check failed at learned step {self.steps} (t = {self.time:.4f} s): max "
                              f"particle speed {v_max / self.dx:.3g} cells/s exceeds {self.v_limit / self.dx:.3g} "
                              f"cells/s ({BLOW_UP_FACTOR:g}x the free fall over the domain height)",
                              self.steps, "blow-up")

    def counters(self) -> dict:
        return {"steps": self.steps, "n_clipped": self.n_clipped}

    @property
    def cells_per_call(self) -> float | None:
        return self.step.cells / self.step.steps if self.step.steps else None
