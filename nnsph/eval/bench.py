"""`nnsph bench`: per-operation timings of both solvers in one process, as in Table 6.1. WCSPH runs
with the pressure force and the viscosity in separate passes so that "pressure forces" holds
only the pressure part; its neighbour search (shared step, timer "neighbours") is its
"neighbour data". The neural pressure force needs no neighbour data, and with the grid
viscosity (the default of a model step) neither does its step; with
``physics.model_viscosity = "sph"`` the step searches neighbours for the viscosity, reported
with it under "viscosity (shared)". Beside the pressure part, "whole_step" times whole steps
(everything but I/O) of WCSPH as a run does it (pressure and viscosity in one pass) and of the
model.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

import torch

from nnsph.eval.compare import host_cpu
from nnsph.factory import WCSPH, build_solver
from nnsph.io.atomic import write_json
from nnsph.pressure.factory import DEFAULT
from nnsph.pressure.factory import pressure_model as make_pressure_model
from nnsph.pressure.wcsph import WCSPHPressure
from nnsph.run import set_threads, simulate
from nnsph.scene.config import Scene
from nnsph.scene.seeding import initial_fluid
from nnsph.simulation import ParticleSolver, SimulationError, make_simulation
from nnsph.sph.params import SPHParams
from nnsph.util.timers import Timers

# Thesis Table 6.1 (ms per step, dam break of 5.2, Python process time).
THESIS_WCSPH = {"density": 0.5047, "pressure": 0.8880, "pressure_forces": 0.8666, "neighbour_data": 1.4749,
                "overall": 3.7342}
THESIS_NEURAL = {"density_grid": 0.5588, "pseudo_pressure_grid": 1.0118, "feature_vector": 0.3719,
                 "prediction": 12.7080, "interpolation": 0.2128, "overall": 14.8633}
THESIS_RATIO = THESIS_NEURAL["overall"] / THESIS_WCSPH["overall"]  # 3.98
# Table rows: (label, timer section); timer sections of the shared step are listed apart.
WCSPH_OPS = (("density", "density"), ("pressure", "pressure"), ("pressure_forces", "pressure_forces"),
             ("neighbour_data", "neighbours"))
NEURAL_OPS = (("density_grid", "density_grid"), ("pseudo_pressure_grid", "pseudo_pressure_grid"),
              ("feature_vector", "feature_vector"), ("prediction", "prediction"),
              ("interpolation", "interpolation"))
ORACLE_OPS = WCSPH_OPS + (("forces_to_grid", "forces_to_grid"), ("interpolation", "interpolation"))


WHOLE = frozenset({"neighbours", "pressure_model"})  # timer sections of the whole-call runs
STEP = frozenset({"step"})  # the whole-step runs


def run_steps(scene: Scene) -> int:
    """Time steps of a whole run of `scene` (its frames at its fps; as `nnsph.run.simulate`)."""
    dt = SPHParams.from_scene(scene).dt
    return int(math.ceil((scene.time.frames - 1) / scene.time.fps / dt - 1e-9)) + 1


def _interleaved_runs(scene: Scene, models: dict, steps: int, warmup: int, chunk: int, clock: str,
                      whole_run: bool = False, progress=None) -> dict:
    """{name: (per-step ms by timer section, steps timed, status)} for each pressure model.

    models: {name: (pressure model, timed sections or None for all)}. The simulations advance
    in turns of `chunk` steps so that they share the machine's load; each section's time is the
    median over the turns of its per-step mean, or with `whole_run` the mean (the whole run's
    average must weigh its early and late phases alike). progress(done, total) is called before
    each turn.
    """
    tick = time.process_time if clock == "process" else time.perf_counter  # process: Table 6.1's clock
    sims = {k: make_simulation(scene, m, timers=Timers(enabled=True, clock=tick, only=only))
            for k, (m, only) in models.items()}
    status = {k: "ok" for k in sims}
    samples: dict[str, list[dict]] = {k: [] for k in sims}
    timed = dict.fromkeys(sims, 0)

    def advance(k, n):
        try:
            for _ in range(n):
                sims[k].step()
        except SimulationError as err:
            status[k] = str(err)

    for k in sims:  # compiles, and lets the column start moving
        advance(k, warmup)
    for start in range(0, steps, chunk):
        if progress is not None:
            progress(start, steps)
        for k, sim in sims.items():
            if status[k] != "ok":
                continue
            sim.timers.total.clear()
            sim.timers.steps = 0
            advance(k, min(chunk, steps - start))
            if sim.timers.steps:
                samples[k].append(sim.timers.per_step_ms())
                timed[k] += sim.timers.steps
    out = {}
    for k, rows in samples.items():
        names = {name for row in rows for name in row}
        stat = np.mean if whole_run else np.median
        ms = {name: float(stat([row.get(name, 0.0) for row in rows])) for name in names}
        out[k] = (ms, timed[k], status[k])
    return out


def bench(scene: Scene, model=None, steps: int | None = None, warmup: int = 20, threads: int | None = None,
          backend: str = "numba", chunk: int = 10, clock: str | None = None, progress=None) -> dict:
    """Table 6.1 for `scene`: ms per step of every pressure-force operation of WCSPH and of the
    neural model (`model` as in `evaluate`), both run here from the same initial state.

    Four runs alternate in turns of `chunk` steps (`_interleaved_runs`): each solver once with a
    timer per operation (the table's rows; a neural model then runs its per-operation path) and
    once with one timer around its whole pressure-force call (the neighbour search and the
    call for WCSPH, the call for the neural model), which gives "overall" and the ratio: what a
    run pays, without the per-operation timers and, for the neural model, through its fused
    path where it has one. "ops_sum" keeps the sums of the rows. Clock "process" (CPU time,
    the thesis's measure; default with one thread) or "wall" (default otherwise).

    steps: timed steps after `warmup` untimed ones; None (default) times the rest of the
    scene's whole run, the mean per step over it, as Table 6.1 ("average time per operation
    each time step", the dam break of 5.2). A short window is not representative: on the thesis
    dam break WCSPH costs about twice as much per step once the column has collapsed as in the
    first 0.2 s, while the column is still a lattice (with the same number of neighbours per
    particle: it is the disorder that costs, branch prediction and memory order in the pair
    loops; docs/benchmarks.md has the figures); the neural step's cost stays flat.
    Returns {"scene", "n_fluid", "grid", "threads", "backend", "clock", "steps", "active_cells_mean",
    "wcsph": {op: ms, "overall"}, "neural": {op: ms, "overall"}, "ops_sum": {"wcsph", "neural"},
    "shared": {"wcsph": {...}, "neural": {...}}, "ratio" (neural / WCSPH overall), "whole_step":
    {"wcsph", "neural", "ratio", "viscosity"} (ms per whole step, the model step's viscosity), "thesis":
    {...}, "status": {...}}. Torch runs on one thread (its spinning pool would otherwise
    compete with Numba's).
    """
    n_fluid = len(initial_fluid(scene)[0])
    n_threads = set_threads(threads, n_fluid)
    torch_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    clock = clock or ("process" if n_threads == 1 else "wall")
    if clock not in ("process", "wall"):
        raise ValueError(f"clock must be 'process' or 'wall', not {clock!r}")
    total = run_steps(scene)
    steps = max(total - warmup, 1) if steps is None else steps
    whole_run = warmup + steps >= total
    model = DEFAULT if model is None else str(model)
    try:
        solver = build_solver(scene, model, backend=backend)
        if not isinstance(solver, ParticleSolver):  # no per-step operations: whole-run speed instead
            return frame_bench(scene, model, None if steps is None or whole_run else steps, threads)
        pressure_model = solver.pressure_model
        runs = _interleaved_runs(scene, {"wcsph": (WCSPHPressure(fuse=False), None),
                                         "neural": (pressure_model, None),
                                         "wcsph_whole": (WCSPHPressure(fuse=False), WHOLE),
                                         "neural_whole": (make_pressure_model(scene, model, backend), WHOLE),
                                         "wcsph_step": (WCSPHPressure(), STEP),
                                         "neural_step": (make_pressure_model(scene, model, backend), STEP)},
                                 steps, warmup, chunk, clock, whole_run, progress)
    finally:
        torch.set_num_threads(torch_threads)
    (wc_ms, wc_steps, _), (nn_ms, nn_steps, _) = runs["wcsph"], runs["neural"]
    wc_whole, nn_whole = runs["wcsph_whole"][0], runs["neural_whole"][0]
    wcsph = {label: wc_ms.get(sec, 0.0) for label, sec in WCSPH_OPS}
    ops = ORACLE_OPS if pressure_model.name == "oracle" else NEURAL_OPS
    neural = {label: nn_ms.get(sec, 0.0) for label, sec in ops}
    ops_sum = {"wcsph": sum(wcsph.values()), "neural": sum(neural.values())}
    wcsph["overall"] = wc_whole.get("neighbours", 0.0) + wc_whole.get("pressure_model", 0.0)
    neural["overall"] = nn_whole.get("pressure_model", 0.0)
    step_wc, step_nn = runs["wcsph_step"][0].get("step", 0.0), runs["neural_step"][0].get("step", 0.0)
    return {
        "scene": scene.name, "n_fluid": n_fluid, "grid": list(scene.shape), "threads": n_threads, "clock": clock,
        "backend": backend if pressure_model.name == "neural" else None, "solver": pressure_model.name,
        "steps": {"wcsph": wc_steps, "neural": nn_steps}, "warmup": warmup,
        "window": "whole run" if whole_run else f"steps {warmup}-{warmup + steps} of {total}",
        "active_cells_mean": pressure_model.cells_per_call,
        "wcsph": wcsph, "neural": neural, "ops_sum": ops_sum,
        "shared": {"wcsph": {"viscosity": wc_ms.get("viscosity", 0.0), "integration": wc_ms.get("integration", 0.0)},
                   "neural": {"viscosity": nn_ms.get("viscosity", 0.0),
                              "neighbours_for_viscosity": nn_ms.get("neighbours", 0.0),
                              "integration": nn_ms.get("integration", 0.0)}},
        "ratio": neural["overall"] / wcsph["overall"] if wcsph["overall"] > 0 else None,
        "whole_step": {"wcsph": step_wc, "neural": step_nn, "ratio": step_nn / step_wc if step_wc > 0 else None,
                       "viscosity": "sph" if scene.physics.model_viscosity == "sph" or pressure_model.needs_neighbours
                       else "grid"},
        "thesis": {"wcsph": THESIS_WCSPH, "neural": THESIS_NEURAL, "ratio": THESIS_RATIO},
        "status": {k: v[2] for k, v in runs.items()},
    }


WARMUP_FRAMES = 3


def _whole_run(scene: Scene, spec: str, frames: int, threads: int | None) -> dict:
    simulate(scene, build_solver(scene, spec), frames=WARMUP_FRAMES, progress=False, threads=threads)
    res = simulate(scene, build_solver(scene, spec), frames=frames, progress=False, threads=threads)
    simulated = (res.trajectory.n_frames - 1) / scene.time.fps
    return {"status": res.status, "frames": res.trajectory.n_frames, "steps": res.steps, "seconds": res.seconds,
            "simulated_seconds": simulated, "sim_seconds_per_wall_second": simulated / max(res.seconds, 1e-12),
            "ms_per_frame": 1e3 * res.seconds / max(res.trajectory.n_frames - 1, 1), "n_clipped": res.n_clipped,
            "solver": res.solver.name, "source": str(res.solver.source)}


def frame_bench(scene: Scene, spec: str, frames: int | None = None, threads: int | None = None) -> dict:
    """Whole-run speed of WCSPH and the solver `spec` (`nnsph.factory`) over `frames` frames
    (default: the scene's) of `scene`, one after the other in this process, each after a short
    warm-up run (compilation, caches); start-up (building the solver) is excluded,
    `nnsph.run.RunResult.seconds` is the frame loop's wall time. "speedup" is the ratio of
    simulated seconds per wall second, solver / WCSPH."""
    frames = frames or scene.time.frames
    wc = _whole_run(scene, WCSPH, frames, threads)
    md = _whole_run(scene, spec, frames, threads)
    return {"kind": "frames", "scene": scene.name, "n_fluid": len(initial_fluid(scene)[0]), "grid": list(scene.shape),
            "threads": threads, "solver": md["solver"], "source": md["source"], "cpu": host_cpu(),
            "wcsph": wc, "model": md,
            "speedup": md["sim_seconds_per_wall_second"] / max(wc["sim_seconds_per_wall_second"], 1e-12)}


def write_bench_json(path, result: dict) -> Path:
    """Write a `bench` result (or a list of them) atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_json(path, result)
