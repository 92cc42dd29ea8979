"""Run a scene to a trajectory: the frame loop, progress reporting and output files.

Orchestration only; the physics lives in the solvers (`nnsph.solver` gives their contract). A run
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

import nnsph
from nnsph.grid.bspline import make_scratch, splat_bspline
from nnsph.io.atomic import write_text
from nnsph.io.trajectory import TRAJECTORY_FILE, FrameRecorder, Trajectory, TrajectoryWriter, write_trajectory
from nnsph.scene.config import Scene, scene_to_toml
from nnsph.pressure.base import PressureModel
from nnsph.simulation import ParticleSolver
from nnsph.solver import Frame, Solver, SolverError
from nnsph.sph.params import SPHParams
from nnsph.util.checks import all_zero, max_abs, non_finite_rows, same_values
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
    solver: Solver | None = field(default=None, repr=False, compare=False)  # the solver that ran (its timers, notes)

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
    """The recorded frames, fluid then boundary particles, into the in-memory recorder and, if
    given, the incremental trajectory file; the boundary rows are written once."""

    def __init__(self, solver: Solver, n_frames: int, rest_density: float, writer_factory=None):
        nf, nb = solver.n_fluid, len(solver.boundary)
        self.nf = nf
        self.rec = FrameRecorder(n_frames, nf + nb)
        self.x = np.zeros((nf + nb, 2))
        self.v = np.zeros((nf + nb, 2))
        self.f = np.zeros((nf + nb, 2))
        self.rho = np.full(nf + nb, rest_density)
        self.p = np.zeros(nf + nb)
        self.x[nf:] = solver.boundary
        self.kinds = np.concatenate([np.zeros(nf, np.int8), np.ones(nb, np.int8)])
        self.writer: TrajectoryWriter | None = writer_factory(self.kinds) if writer_factory else None

    def record(self, t: float, fr: Frame) -> None:
        nf = self.nf
        self.x[:nf] = fr.x
        self.v[:nf] = fr.v
        self.f[:nf] = fr.f
        self.rho[:nf] = fr.rho
        self.p[:nf] = fr.p
        self.rec.record(t, self.x, self.v, self.f, self.rho, self.p)
        if self.writer is not None:
            self.writer.append(t, self.x, self.v, self.f, self.rho, self.p)


class FrameChecks:
    """The frame loop's health checks, the same for every solver (`nnsph.solver`): a non-finite
    recorded value; a fluid frozen while gravity acts (every velocity exactly zero and no
    position changed over a whole frame); for a solver that reports a pressure force, one above
    `FORCE_FACTOR` m c0^2 / h (no weakly compressible fluid's pressure comes near it), and a force
    that has been identically zero in every frame so far while gravity acts and some cell
    holds more than `COMPRESSED` times its volume of fluid (quadratic B-spline volume fraction):
    a fluid compressed by its weight that never had a pressure force (a saturated or broken
    model). A free fall, a lattice at rest, or a working model whose force vanishes for a frame
    (a thin settled layer, a falling clump) pass."""

    COMPRESSED = 1.25
    FORCE_FACTOR = 1e3  # a pressure acceleration above 1000 c0^2 / h is no fluid's

    FIELDS = ("position", "velocity", "pressure force", "density", "pressure")

    def __init__(self, scene: Scene, solver: Solver):
        self.gravity = bool(np.any(np.asarray(scene.g) != 0.0))
        self.reports_force = solver.reports_force
        self.had_force = False  # a nonzero pressure force in some frame so far
        self.x_prev = np.zeros((solver.n_fluid, 2))
        self.dx, self.shape = scene.dx, scene.shape
        P = SPHParams.from_scene(scene)
        self.max_force = self.FORCE_FACTOR * solver.attrs().get("particle_mass", P.m) * P.c0 ** 2 / P.h

    def __call__(self, k: int, t: float, fr: Frame, step: int) -> None:
        for name, a in zip(self.FIELDS, (fr.x, fr.v, fr.f, fr.rho, fr.p)):
            n_bad, first = non_finite_rows(a.reshape(len(a), -1))
            if n_bad:
                raise SolverError(f"NaN check failed at frame {k} (t = {t:.4f} s, step {step}): non-finite {name} "
                                  f"({a[first]}) at particle {first}, {n_bad} particle(s) in all", step, "nan")
        where = f"at frame {k} (t = {t:.4f} s, step {step})"
        if self.reports_force and (f_max := max_abs(fr.f)) > self.max_force:
            raise SolverError(f"force check failed {where}: a pressure force of {f_max:.3g} exceeds "
                              f"{self.FORCE_FACTOR:g} m c0^2 / h = {self.max_force:.3g} (a broken pressure model)",
                              step, "force")
        if self.gravity and len(fr.x):
            if k > 0 and all_zero(fr.v) and same_values(fr.x, self.x_prev):
                raise SolverError(f"frozen-fluid check failed {where}: every fluid velocity is exactly 0 and no "
                                  "particle moved over the frame while gravity acts (a broken model or state)",
                                  step, "frozen")
            if self.reports_force and not self.had_force:
                self.had_force = not all_zero(fr.f)
            if self.reports_force and not self.had_force and (phi := self._fullest(fr.x)) > self.COMPRESSED:
                raise SolverError(f"zero-force check failed {where}: the pressure force has been exactly 0 on "
                                  f"every fluid particle in every frame while gravity acts, and a cell holds "
                                  f"{phi:.2f} times its volume of fluid (a saturated or broken pressure model)",
                                  step, "zero-force")
        self.x_prev[:] = fr.x

    def _fullest(self, x: np.ndarray) -> float:
        """The largest fluid volume fraction of a cell (one particle per cell at rest)."""
        phi = np.zeros(self.shape)
        splat_bspline(x, np.ones(len(x)), self.dx, phi, make_scratch(self.shape))
        return float(phi.max())


def _static_attrs(scene: Scene, solver: Solver, name: str) -> dict:
    P = SPHParams.from_scene(scene)
    return {
        "solver": name,
        "source": str(solver.source),
        "notes": "; ".join(solver.notes),
        "cell_size": scene.dx,
        "domain_cells": list(scene.shape),
        "wall": scene.domain.wall,
        "obstacles": np.array([[*o.min, *o.max] for o in scene.obstacle], dtype=np.float64).reshape(-1, 4),
        "particle_mass": P.m,
        "rest_density": P.rho0,
        "dt": solver.dt,
        **solver.attrs(),
    }


def as_solver(scene: Scene, solver: Solver | PressureModel | None, initial=None, timers: Timers | None = None,
              params: SPHParams | None = None) -> Solver:
    """`solver` itself, or WCSPH's step with the pressure model `solver` (None: WCSPH's own)."""
    if isinstance(solver, Solver):
        if initial is not None or params is not None:
            raise ValueError("initial and params are the solver's own: build the solver with them")
        return solver
    return ParticleSolver(scene, solver, initial=initial, timers=timers, params=params)


def simulate(scene: Scene, solver: Solver | PressureModel | None = None, frames: int | None = None,
             progress: bool = True, timers: Timers | None = None, solver_name: str | None = None,
             on_frame: Callable[[int, object], None] | None = None, threads: int | None = None,
             params: SPHParams | None = None, out_dir: str | os.PathLike | None = None,
             initial: tuple[np.ndarray, np.ndarray] | None = None) -> RunResult:
    """Run `scene` for `frames` frames (default: the scene's), recording frame k at t = k / fps:
    the one frame loop of every solver (`nnsph.solver` gives the contract).

    solver: a built `Solver`, or a pressure model for WCSPH's step (None: WCSPH). A failed
    health check (the solver's own, or `FrameChecks`) stops the run and the result keeps every
    frame recorded before it. `threads`: Numba threads for this run (default: 1 below 3000 fluid
    particles, where thread start-up costs more than it saves, else all). `initial`: fluid (x0,
    v0) instead of the scene's seeding, and `params` other SPH parameters, for a pressure-model
    run (a built solver has its own). `on_frame(k, state)`: called after frame k is recorded
    with the solver's `state` (a particle run's `nnsph.simulation.Simulation`).

    out_dir: write DIR/scene.toml, then append the frames to DIR/trajectory.h5 as they come,
    status "running" until the end, then the final status. In the main thread, SIGINT or SIGTERM
    then finish the current frame, close the file with status "interrupted" and raise
    `RunInterrupted`.
    """
    solver = as_solver(scene, solver, initial, timers, params)
    set_threads(threads, solver.n_fluid)
    n_frames = frames or scene.time.frames
    fps = scene.time.fps
    name = solver_name or solver.name
    attrs = _static_attrs(scene, solver, name)
    scene_text = scene_to_toml(scene)
    factory = None
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_text(out / "scene.toml", scene_text)

        def factory(kinds):
            return TrajectoryWriter(out / TRAJECTORY_FILE, kinds, scene_text, nnsph.__version__, attrs,
                                    flush_every=FLUSH_EVERY)
    sink = _FrameSink(solver, n_frames, attrs["rest_density"], factory)
    checks = FrameChecks(scene, solver)
    status = OK
    t0 = time.perf_counter()
    bar = _progress(progress, f"{scene.name} [{name}]", n_frames)
    try:
        with _SignalLatch(sink.writer is not None) as latch, bar:
            for k in range(n_frames):
                t = k / fps
                if k > 0:
                    solver.advance(t)
                fr = solver.frame()
                checks(k, t, fr, solver.counters()["steps"])
                sink.record(t, fr)
                if on_frame is not None:
                    on_frame(k, solver.state)
                bar.advance(k + 1)
                if latch.signum is not None and k + 1 < n_frames:
                    status = INTERRUPTED
                    break
    except SolverError as err:
        status = str(err)
    except BaseException as exc:
        if sink.writer is not None:
            with contextlib.suppress(Exception):  # the first error is the one to report
                sink.writer.close(INTERRUPTED if isinstance(exc, KeyboardInterrupt) else
                                  f"failed: {type(exc).__name__}: {exc}", solver.counters())
        raise
    seconds = time.perf_counter() - t0
    counts = solver.counters()
    final = {"status": status, "steps": counts["steps"], "n_clipped": counts["n_clipped"]}
    path = sink.writer.close(status, final) if sink.writer is not None else None
    traj = sink.rec.to_trajectory(sink.kinds, scene_text, nnsph.__version__, {**attrs, **final})
    result = RunResult(traj, status, counts["steps"], seconds, counts["n_clipped"], path, solver)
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

    def advance(self, done: int) -> None:
        pass


class _Bar:
    """Rich progress bar over frames (rate and time remaining), refreshed at most 10 times a second."""

    def __init__(self, label: str, total: int):
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self.progress = Progress(TextColumn("{task.description}"), BarColumn(),
                                 TextColumn("{task.completed}/{task.total} frames"),
                                 TextColumn("{task.fields[rate]:>7.1f} frames/s"), TimeRemainingColumn(),
                                 transient=False)
        self.task = self.progress.add_task(label, total=total, rate=0.0)
        self.total = total

    def __enter__(self):
        self.t0 = self.last = time.perf_counter()
        self.progress.__enter__()
        return self

    def __exit__(self, *exc):
        self.progress.__exit__(*exc)
        return False

    def advance(self, done: int) -> None:
        now = time.perf_counter()
        if done == self.total or now - self.last > 0.1:
            self.last = now
            self.progress.update(self.task, completed=min(done, self.total), rate=done / max(now - self.t0, 1e-9))


def _progress(enabled: bool, label: str, total: int):
    return _Bar(label, total) if enabled else _NoBar()
