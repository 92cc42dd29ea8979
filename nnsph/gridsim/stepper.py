"""The frame stepper: a scene's whole trajectory with the learned grid simulator.

`GridSimModel` is a `nnsph.pressure.base.FrameModel`: `nnsph.run.simulate` hands it the run.
Frame k is recorded at t = k / fps, like WCSPH's, after k * n learned steps (n = learned
steps per frame, `nnsph.gridsim.spec.check_scene`). The trajectory file has the WCSPH layout
(`nnsph.io.trajectory`): fluid then boundary particles (the scene's solid-cell centres near
the fluid region, as WCSPH's); velocities are the step-average velocities V; densities are
rho0 and pressures and pressure forces 0 (the model has none); attrs ``steps`` counts learned
steps and ``n_clipped`` the particles projected out of solids (so ``clamped_fraction`` is per
particle and learned step). Timers: ``grid_state``, ``network``, ``advection``, ``corrector``
per learned step. A non-finite position or velocity stops the run with a status naming the
field and the frame.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import numpy as np
import torch

import nnsph
from nnsph.gridsim.spec import GridSimSpec, check_scene
from nnsph.gridsim.particles import max_speed
from nnsph.gridsim.step import LearnedStep
from nnsph.io.atomic import write_text
from nnsph.io.trajectory import TRAJECTORY_FILE, FrameRecorder, TrajectoryWriter
from nnsph.models.modelfile import LoadedModel
from nnsph.pressure.base import FrameModel
from nnsph.scene.config import Scene, scene_to_toml
from nnsph.scene.seeding import initial_fluid
from nnsph.sph.boundary import boundary_particles
from nnsph.sph.params import SPHParams
from nnsph.util.timers import Timers

GRIDSIM = "gridsim"
BLOW_UP_FACTOR = 5.0  # a speed above 5x the free fall over the domain height is a blown-up run


def speed_limit(scene: Scene, v0: np.ndarray) -> float:
    """Largest plausible particle speed [length/s]: BLOW_UP_FACTOR x max(free-fall speed over the
    domain height sqrt(2 |g| H), the fastest initial speed, one cell per second). WCSPH's runs of
    the bundled scenes peak at 1.4-1.9x the free-fall speed (splash droplets)."""
    fall = np.sqrt(2.0 * np.linalg.norm(scene.g) * scene.shape[1] * scene.dx)
    return BLOW_UP_FACTOR * max(fall, max_speed(v0.reshape(-1, 1, 2)), scene.dx)


class GridSimModel(FrameModel):
    """A trained gridsim model fitted to `scene` (`ModelSpecError` if it does not fit).
    runtime: run-time spec changes for ablations (flip, corrector_iterations, ...)."""

    name = GRIDSIM

    def __init__(self, scene: Scene, loaded: LoadedModel, **runtime):
        super().__init__(source=str(loaded.path))
        self.loaded = loaded
        self.spec = GridSimSpec.from_json(loaded.meta["feature_spec"])
        if runtime:
            self.spec = self.spec.with_runtime(**runtime)
            self.notes.append("run-time options " + ", ".join(f"{k}={v}" for k, v in sorted(runtime.items())))
        self.steps_per_frame = check_scene(self.spec, scene)
        self.net = loaded.net

    @property
    def cells_per_call(self) -> float | None:
        return self.active_total / self.calls if self.calls else None

    def run_frames(self, scene: Scene, frames: int | None = None, progress: bool = False,
                   timers: Timers | None = None, solver_name: str | None = None, out_dir=None,
                   initial: tuple[np.ndarray, np.ndarray] | None = None, threads: int | None = None, **_):
        from nnsph.run import INTERRUPTED, OK, RunInterrupted, RunResult, _SignalLatch, FLUSH_EVERY, set_threads

        timers = timers or Timers(enabled=False)
        x0, v0 = initial if initial is not None else initial_fluid(scene)
        x = np.array(x0, dtype=np.float64)
        V = np.array(v0, dtype=np.float64)
        V_prev = V.copy()
        n = len(x)
        P = SPHParams.from_scene(scene)
        set_threads(threads, n)
        torch_threads = torch.get_num_threads()
        torch.set_num_threads(1)
        xb = boundary_particles(scene.solid_mask(), scene.dx)
        kinds = np.concatenate([np.zeros(n, np.int8), np.ones(len(xb), np.int8)])
        n_frames = frames or scene.time.frames
        frame_dt = 1.0 / scene.time.fps
        attrs = {"solver": solver_name or self.name, "cell_size": scene.dx, "domain_cells": list(scene.shape),
                 "wall": scene.domain.wall,
                 "obstacles": np.array([[*o.min, *o.max] for o in scene.obstacle], dtype=np.float64).reshape(-1, 4),
                 "particle_mass": P.m, "rest_density": P.rho0, "dt": self.spec.step_seconds}
        scene_text = scene_to_toml(scene)
        writer = None
        if out_dir is not None:
            out = Path(out_dir)
            out.mkdir(parents=True, exist_ok=True)
            write_text(out / "scene.toml", scene_text)
            writer = TrajectoryWriter(out / TRAJECTORY_FILE, kinds, scene_text, nnsph.__version__, attrs,
                                      flush_every=FLUSH_EVERY)
        rec = FrameRecorder(n_frames, n + len(xb))
        X = np.zeros((n + len(xb), 2))
        X[n:] = xb
        Vout = np.zeros_like(X)
        zeros2 = np.zeros_like(X)
        rho = np.full(n + len(xb), P.rho0)
        zeros1 = np.zeros(n + len(xb))
        step = LearnedStep(self.spec, self.net, scene.solid_mask(), scene.g, n)
        v_limit = speed_limit(scene, V)
        status, clamps, steps = OK, 0, 0
        t0 = time.perf_counter()
        try:
            with _SignalLatch(writer is not None) as latch:
                for k in range(n_frames):
                    if k > 0:
                        for _ in range(self.steps_per_frame):
                            clamps += step(x, V, V_prev, timers)
                            steps += 1
                        timers.steps = steps
                    bad = [name for name, a in (("positions", x), ("velocities", V)) if not np.isfinite(a).all()]
                    if bad:
                        status = f"non-finite {bad[0]} at frame {k} (learned step {steps})"
                        break
                    v_max = max_speed(V.reshape(n, 1, 2))
                    if v_max > v_limit:  # the frame is not kept: the trajectory ends at the last good one
                        status = (f"blew up at frame {k} (learned step {steps}): max particle speed "
                                  f"{v_max / scene.dx:.3g} cells/s exceeds {v_limit / scene.dx:.3g} cells/s "
                                  f"({BLOW_UP_FACTOR:g}x the free fall over the domain height)")
                        break
                    X[:n] = x
                    Vout[:n] = V
                    rec.record(k * frame_dt, X, Vout, zeros2, rho, zeros1)
                    if writer is not None:
                        writer.append(k * frame_dt, X, Vout, zeros2, rho, zeros1)
                    if latch.signum is not None and k + 1 < n_frames:
                        status = INTERRUPTED
                        break
        except BaseException as exc:
            if writer is not None:
                with contextlib.suppress(Exception):
                    writer.close(INTERRUPTED if isinstance(exc, KeyboardInterrupt) else
                                 f"failed: {type(exc).__name__}: {exc}", {"steps": steps})
            raise
        finally:
            torch.set_num_threads(torch_threads)
        seconds = time.perf_counter() - t0
        self.active_total += step.cells
        self.calls += step.steps
        final = {"status": status, "steps": steps, "n_clipped": clamps}
        path = writer.close(status, final) if writer is not None else None
        traj = rec.to_trajectory(kinds, scene_text, nnsph.__version__, {**attrs, **final})
        result = RunResult(traj, status, steps, seconds, clamps, path)
        if status == INTERRUPTED:
            raise RunInterrupted(result, latch.signum)
        return result
