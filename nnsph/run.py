"""Run a scene to a trajectory: the frame loop, progress reporting and output files.

Orchestration only; the physics lives in nnsph.sph and the injected pressure model. A run
given an output folder appends its frames to DIR/trajectory.h5 as they come
(`nnsph.io.trajectory.TrajectoryWriter`) and, in the main thread, turns SIGINT and SIGTERM
into a clean stop: the current frame is finished, the file gets status "interrupted", and
`RunInterrupted` (a KeyboardInterrupt) carries the result to the caller.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

import nnsph
from nnsph.io.atomic import write_text
from nnsph.io.trajectory import TRAJECTORY_FILE, FrameRecorder, Trajectory, TrajectoryWriter, write_trajectory
from nnsph.scene.config import Scene, scene_to_toml
from nnsph.pressure.base import FrameModel, PressureModel
from nnsph.simulation import Simulation, SimulationError, make_simulation
from nnsph.sph.params import SPHParams
from nnsph.util.timers import Timers

OK, INTERRUPTED = "ok", "interrupted"  # run statuses; a failed run's status is its diagnostic
FLUSH_EVERY = 10  # frames between flushes of an incremental trajectory file


@dataclass(frozen=True)
class RunResult:
    """A finished, failed or interrupted run: its frames and how it ended (`ok` is status "ok")."""

    trajectory: Trajectory
    status: str              # "ok", "interrupted", or the diagnostic that stopped the run
    steps: int
    seconds: float
    n_clipped: int           # particle-steps where collision enforcement zeroed a velocity
    path: Path | None = None  # the trajectory file written as the run went, if any

    @property
    def ok(self) -> bool:
        return self.status == OK

    @property
    def steps_per_s(self) -> float:
        return self.steps / max(self.seconds, 1e-9)


class RunInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped a run after a whole frame; `.result` holds the frames kept
    (also in `.result.path`), `.signum` the signal, so a CLI can exit 128 + signum."""

    def __init__(self, result: RunResult, signum: int):
        self.result, self.signum = result, signum
        where = f" in {result.path}" if result.path else ""
        super().__init__(f"interrupted by {signal.Signals(signum).name}: kept {result.trajectory.n_frames} "
                         f"frame(s){where}")


class _SignalLatch:
    """While active (main thread only), SIGINT and SIGTERM set `signum` instead of raising; a
    second signal raises KeyboardInterrupt at once. Signals the process ignores stay ignored."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, enabled: bool):
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.signum: int | None = None
        self.saved: dict[int, object] = {}

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> "_SignalLatch":
        if self.enabled:
            for sig in self.SIGNALS:
                old = signal.getsignal(sig)
                if old is not signal.SIG_IGN:
                    self.saved[sig] = old
                    signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> bool:
        for sig, old in self.saved.items():
            signal.signal(sig, old)
        return False


class _FrameSink:
    """Copies the sorted simulation state into original particle order, fluid then boundary,
    into the in-memory recorder and, if given, the incremental trajectory file."""

    def __init__(self, sim: Simulation, n_frames: int, writer_factory=None):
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
        self.writer: TrajectoryWriter | None = writer_factory(self.kinds) if writer_factory else None

    def record(self, sim: Simulation) -> None:
        ids = sim.ids
        self.x[ids] = sim.x
        self.v[ids] = sim.v
        self.f[ids] = sim.f_p
        self.rho[ids] = sim.rho
        self.p[ids] = sim.p
        self.rec.record(sim.t, self.x, self.v, self.f, self.rho, self.p)
        if self.writer is not None:
            self.writer.append(sim.t, self.x, self.v, self.f, self.rho, self.p)


def _static_attrs(scene: Scene, sim: Simulation, solver: str) -> dict:
    return {
        "solver": solver,
        "cell_size": scene.dx,
        "domain_cells": list(scene.shape),
        "wall": scene.domain.wall,
        "obstacles": np.array([[*o.min, *o.max] for o in scene.obstacle], dtype=np.float64).reshape(-1, 4),
        "particle_mass": sim.params.m,
        "rest_density": sim.params.rho0,
        "dt": sim.params.dt,
    }


def simulate(scene: Scene, pressure_model: PressureModel | None = None, frames: int | None = None,
             progress: bool = True, timers: Timers | None = None, solver_name: str | None = None,
             on_frame: Callable[[int, Simulation], None] | None = None, threads: int | None = None,
             params: SPHParams | None = None, out_dir: str | os.PathLike | None = None,
             initial: tuple[np.ndarray, np.ndarray] | None = None) -> RunResult:
    """Run `scene` for `frames` frames (default: the scene's), recording frame k at t = k / fps.

    Each recorded frame holds the state and the pressure force computed from it (the force
    used for the next step), so (features, force) pairs are consistent. A failed health check
    (NaN or inf in the state or the forces, CFL, escape) stops the run and the result keeps
    every frame recorded before it; no frame with a non-finite force is recorded. `threads`:
    Numba threads for this run (default: 1 below 3000 fluid particles, where thread start-up
    costs more than it saves, else all). `initial`: fluid (x0, v0) instead of the scene's seeding.

    out_dir: write DIR/scene.toml, then append the frames to DIR/trajectory.h5 as they come,
    status "running" until the end, then the final status. In the main thread, SIGINT or SIGTERM
    then finish the current frame, close the file with status "interrupted" and raise
    `RunInterrupted`.

    A `FrameModel` (a learned simulator of whole frames) runs the scene itself (`run_frames`);
    `on_frame` and `params` do not apply to it.
    """
    if isinstance(pressure_model, FrameModel):
        return pressure_model.run_frames(scene, frames=frames, progress=progress, timers=timers,
                                         solver_name=solver_name, out_dir=out_dir, initial=initial, threads=threads)
    sim = make_simulation(scene, pressure_model, *(initial or (None, None)), timers=timers, params=params)
    set_threads(threads, sim.n_fluid)
    n_frames = frames or scene.time.frames
    frame_dt = 1.0 / scene.time.fps
    dt = sim.params.dt
    total_steps = int(np.ceil((n_frames - 1) * frame_dt / dt - 1e-9)) + 1
    attrs = _static_attrs(scene, sim, solver_name or sim.pressure_model.name)
    scene_text = scene_to_toml(scene)
    factory = None
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_text(out / "scene.toml", scene_text)

        def factory(kinds):
            return TrajectoryWriter(out / TRAJECTORY_FILE, kinds, scene_text, nnsph.__version__, attrs,
                                    flush_every=FLUSH_EVERY)
    sink = _FrameSink(sim, n_frames, factory)
    status = OK
    t0 = time.perf_counter()
    bar = _progress(progress, f"{scene.name} [{sim.pressure_model.name}]", total_steps)
    k = 0
    try:
        with _SignalLatch(sink.writer is not None) as latch, bar:
            while True:
                sim.prepare()
                if sim.t >= k * frame_dt - 0.5 * dt:
                    sim.check_forces()  # a recorded frame never shows a non-finite force
                    sink.record(sim)
                    if on_frame is not None:
                        on_frame(k, sim)
                    k += 1
                    if k == n_frames:
                        break
                    if latch.signum is not None:
                        status = INTERRUPTED
                        break
                sim.integrate()
                sim.check()
                bar.advance(sim.step_count)
    except SimulationError as err:
        status = str(err)
    except BaseException as exc:
        if sink.writer is not None:
            with contextlib.suppress(Exception):  # the first error is the one to report
                sink.writer.close(INTERRUPTED if isinstance(exc, KeyboardInterrupt) else
                                  f"failed: {type(exc).__name__}: {exc}", {"steps": sim.step_count})
        raise
    seconds = time.perf_counter() - t0
    final = {"status": status, "steps": sim.step_count, "n_clipped": sim.n_clipped}
    path = sink.writer.close(status, final) if sink.writer is not None else None
    traj = sink.rec.to_trajectory(sink.kinds, scene_text, nnsph.__version__, {**attrs, **final})
    result = RunResult(traj, status, sim.step_count, seconds, sim.n_clipped, path)
    if status == INTERRUPTED:
        raise RunInterrupted(result, latch.signum)
    return result


def set_threads(threads: int | None, n_fluid: int) -> int:
    """Set Numba's thread count for a run; returns it."""
    import numba

    n = threads or (1 if n_fluid < 3000 else numba.config.NUMBA_NUM_THREADS)
    n = max(1, min(n, numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n


def write_run(out_dir: str | os.PathLike, scene: Scene, result: RunResult) -> Path:
    """Write DIR/scene.toml (resolved) and DIR/trajectory.h5, both atomically (a run given
    `simulate(out_dir=DIR)` has written them already: the file is returned as it is)."""
    out = Path(out_dir)
    if result.path is not None and Path(result.path).resolve() == (out / TRAJECTORY_FILE).resolve():
        return Path(result.path)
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
