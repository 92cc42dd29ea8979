"""Run a scene to a trajectory: the frame loop, progress reporting and output files.

Orchestration only; the physics lives in nnsph.sph and the injected pressure model.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

import nnsph
from nnsph.io.atomic import write_text
from nnsph.io.trajectory import FrameRecorder, Trajectory, write_trajectory
from nnsph.scene.config import Scene, scene_to_toml
from nnsph.pressure.base import PressureModel
from nnsph.simulation import Simulation, SimulationError, make_simulation
from nnsph.sph.params import SPHParams
from nnsph.util.timers import Timers


@dataclass(frozen=True)
class RunResult:
    trajectory: Trajectory
    status: str              # "ok" or the blow-up diagnostic
    steps: int
    seconds: float
    n_clipped: int           # particle-steps where collision enforcement zeroed a velocity

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def steps_per_s(self) -> float:
        return self.steps / max(self.seconds, 1e-9)


class _FrameSink:
    """Copies the sorted simulation state into original particle order, fluid then boundary."""

    def __init__(self, sim: Simulation, n_frames: int):
        nf, nb = sim.n_fluid, len(sim.xb)
        self.nf = nf
        self.rec = FrameRecorder(n_frames, nf + nb)
        self.x = np.zeros((nf + nb, 2))
        self.v = np.zeros((nf + nb, 2))
        self.f = np.zeros((nf + nb, 2))
        self.rho = np.full(nf + nb, sim.params.rho0)
        self.p = np.zeros(nf + nb)
        self.x[nf:] = sim.xb
        self.kinds = np.concatenate([np.zeros(nf, np.int8), np.ones(nb, np.int8)])

    def record(self, sim: Simulation) -> None:
        ids = sim.ids
        self.x[ids] = sim.x
        self.v[ids] = sim.v
        self.f[ids] = sim.f_p
        self.rho[ids] = sim.rho
        self.p[ids] = sim.p
        self.rec.record(sim.t, self.x, self.v, self.f, self.rho, self.p)


def simulate(scene: Scene, pressure_model: PressureModel | None = None, frames: int | None = None,
             progress: bool = True, timers: Timers | None = None, solver_name: str | None = None,
             on_frame: Callable[[int, Simulation], None] | None = None, threads: int | None = None,
             params: SPHParams | None = None) -> RunResult:
    """Run `scene` for `frames` frames (default: the scene's), recording frame k at t = k / fps.

    Each recorded frame holds the state and the pressure force computed from it (the force
    used for the next step), so (features, force) pairs are consistent. A failed health check
    stops the run and the result keeps every frame recorded before it. `threads`: Numba
    threads for this run (default: 1 below 3000 fluid particles, where thread start-up costs
    more than it saves, else all).
    """
    sim = make_simulation(scene, pressure_model, timers=timers, params=params)
    set_threads(threads, sim.n_fluid)
    n_frames = frames or scene.time.frames
    frame_dt = 1.0 / scene.time.fps
    dt = sim.params.dt
    total_steps = int(np.ceil((n_frames - 1) * frame_dt / dt - 1e-9)) + 1
    sink = _FrameSink(sim, n_frames)
    status = "ok"
    t0 = time.perf_counter()
    bar = _progress(progress, f"{scene.name} [{sim.pressure_model.name}]", total_steps)
    k = 0
    try:
        with bar:
            while True:
                sim.prepare()
                if sim.t >= k * frame_dt - 0.5 * dt:
                    sink.record(sim)
                    if on_frame is not None:
                        on_frame(k, sim)
                    k += 1
                    if k == n_frames:
                        break
                sim.integrate()
                sim.check()
                bar.advance(sim.step_count)
    except SimulationError as err:
        status = str(err)
    seconds = time.perf_counter() - t0
    attrs = {
        "solver": solver_name or sim.pressure_model.name,
        "status": status,
        "cell_size": scene.dx,
        "domain_cells": list(scene.shape),
        "wall": scene.domain.wall,
        "obstacles": np.array([[*o.min, *o.max] for o in scene.obstacle], dtype=np.float64).reshape(-1, 4),
        "particle_mass": sim.params.m,
        "rest_density": sim.params.rho0,
        "dt": dt,
        "steps": sim.step_count,
        "n_clipped": sim.n_clipped,
    }
    traj = sink.rec.to_trajectory(sink.kinds, scene_to_toml(scene), nnsph.__version__, attrs)
    return RunResult(traj, status, sim.step_count, seconds, sim.n_clipped)


def set_threads(threads: int | None, n_fluid: int) -> int:
    """Set Numba's thread count for a run; returns it."""
    import numba

    n = threads or (1 if n_fluid < 3000 else numba.config.NUMBA_NUM_THREADS)
    n = max(1, min(n, numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n


def write_run(out_dir: str | os.PathLike, scene: Scene, result: RunResult) -> Path:
    """Write DIR/scene.toml (resolved) and DIR/trajectory.h5, both atomically."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "scene.toml", scene_to_toml(scene))
    return write_trajectory(out / "trajectory.h5", result.trajectory)


class _NoBar:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def advance(self, step: int) -> None:
        pass


class _Bar:
    """Rich progress bar over time steps, refreshed at most every 50 steps."""

    def __init__(self, label: str, total: int):
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self.progress = Progress(TextColumn("{task.description}"), BarColumn(),
                                 TextColumn("{task.completed}/{task.total} steps"),
                                 TextColumn("{task.fields[rate]:>8.0f} steps/s"), TimeRemainingColumn(),
                                 transient=False)
        self.task = self.progress.add_task(label, total=total, rate=0.0)
        self.total = total

    def __enter__(self):
        self.t0 = time.perf_counter()
        self.progress.__enter__()
        return self

    def __exit__(self, *exc):
        self.progress.__exit__(*exc)
        return False

    def advance(self, step: int) -> None:
        if step % 50 == 0:
            rate = step / max(time.perf_counter() - self.t0, 1e-9)
            self.progress.update(self.task, completed=min(step, self.total), rate=rate)


def _progress(enabled: bool, label: str, total: int):
    return _Bar(label, total) if enabled else _NoBar()
