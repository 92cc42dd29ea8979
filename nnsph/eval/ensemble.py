"""Ensembles: K runs of a solver from nudged initial states, their statistics, and WCSPH's
member-to-member distance (the noise floor no model can beat).

Member k of every solver starts from the same state: the scene's seeding with a seeded,
physically irrelevant nudge on the initial velocity (`Nudge`); member 0 is un-nudged, so a
one-member ensemble is the plain run. A chaotic flow turns the nudge into a different run;
a model is judged by the median over members and against the floor.

Jobs are plain frozen dataclasses holding the scene as TOML text, so they travel to worker
processes; each member builds its own solver through the factory (`nnsph.factory`).
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import nnsph
from nnsph.eval.metrics import PAIR_METRICS, RUN_METRICS, jsonable, pair_metrics, run_metrics, sinkhorn_self
from nnsph.io.trajectory import TRAJECTORY_FILE, Trajectory, open_trajectory_file, read_trajectory
from nnsph.pressure.base import PressureModel
from nnsph.io.atomic import write_json
from nnsph.factory import SOLVERS, WCSPH, build_solver, parse_spec
from nnsph.models.modelfile import BUNDLED, bundled_model_path
from nnsph.run import RunResult, simulate
from nnsph.simulation import ParticleSolver
from nnsph.solver import Solver
from nnsph.scene.config import Scene, scene_from_dict
from nnsph.scene.seeding import initial_fluid
from nnsph.sph.params import SPHParams

RUN_RECORD = "run.json"  # beside a member's trajectory: its job key and run_info
NUDGE = 1e-6  # cells/s: far below anything physical (gravity gives ~3e-1 cells/s per frame)


@dataclass(frozen=True)
class Nudge:
    """Member k > 0 adds scale * N(0, 1) cells/s to each initial velocity component, drawn by
    `np.random.default_rng([seed, k])`; member 0 is un-nudged."""

    scale: float = NUDGE
    seed: int = 0

    def member_seed(self, k: int) -> list[int] | None:
        return None if k == 0 else [self.seed, k]

    def initial_state(self, scene: Scene, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Fluid (x0 [n, 2], v0 [n, 2]) of member k [length, length/s]."""
        x0, v0 = initial_fluid(scene)
        if k > 0:
            rng = np.random.default_rng(self.member_seed(k))
            v0 = v0 + self.scale * scene.dx * rng.standard_normal(v0.shape)
        return x0, v0

    def record(self, members: int) -> dict:
        """The nudge as metrics.json records it."""
        return {"field": "velocity", "scale": self.scale, "units": "cells/s",
                "distribution": "independent standard normal per particle and axis, times scale",
                "rng": "numpy default_rng(seed); member 0 un-nudged", "seed": self.seed,
                "member_seeds": [self.member_seed(k) for k in range(members)]}


@dataclass(frozen=True)
class RunJob:
    """One member run: `model` is a factory name or model path (`WCSPH` for the reference)."""

    scene_toml: str
    model: str
    member: int
    out_dir: str
    nudge: Nudge = field(default_factory=Nudge)
    frames: int | None = None
    resume: bool = False  # reuse a finished run of the same key (`finished_run`)


@dataclass(frozen=True)
class PairJob:
    """Pair metrics of the runs in two run folders; `series`: also both runs' per-frame series."""

    scene_toml: str
    ref_dir: str
    model_dir: str
    direction: str
    self_ref: tuple[float, ...] | None = None
    self_model: tuple[float, ...] | None = None
    series: bool = False


def pair_job(scene_toml: str, ref: dict, model: dict, direction: str, series: bool = False) -> PairJob:
    """The `PairJob` of two member runs (`run_info`s), reusing their Sinkhorn self terms."""
    def terms(info):
        return None if info["sinkhorn_self"] is None else tuple(info["sinkhorn_self"])

    return PairJob(scene_toml, ref["dir"], model["dir"], direction, terms(ref), terms(model), series)


def job_scene(scene_toml: str) -> Scene:
    return scene_from_dict(tomllib.loads(scene_toml), source="<ensemble job>")


def simulate_member(scene: Scene, model: PressureModel | str, member: int, nudge: Nudge, frames: int | None = None,
                    threads: int | None = None, progress: bool = False, solver_name: str | None = None,
                    out_dir: str | None = None) -> RunResult:
    """Run member `member` of `model` (a solver spec, `nnsph.factory`, or a built pressure
    model for WCSPH's step) from its nudged initial state; with out_dir, its frames go to
    DIR/trajectory.h5 as they come (`nnsph.run.simulate`)."""
    initial = nudge.initial_state(scene, member)
    solver = (ParticleSolver(scene, model, initial=initial) if isinstance(model, PressureModel)
              else build_solver(scene, model, initial=initial))
    return simulate(scene, solver, frames=frames, progress=progress, threads=threads, solver_name=solver_name,
                    out_dir=out_dir)


def run_info(scene: Scene, res: RunResult, model: Solver, member: int) -> dict:
    """What a member run reports: its status, timing, single-run scalars and Sinkhorn self terms.
    Its folder is not part of it: the folder is the job's (`run_member` adds it as "dir"), so a
    run.json stays true when its output folder moves."""
    P = SPHParams.from_scene(scene)
    scalars, _ = run_metrics(res.trajectory, P.rho0, P.h, P.m, scene.solid_mask(), scene.dx, "+x")
    ok = scalars["status"] == "ok"
    return jsonable({
        "member": member, "solver": model.name, "source": model.source, "notes": list(model.notes),
        "status": scalars["status"], "steps": res.steps, "seconds": res.seconds, "steps_per_s": res.steps_per_s,
        "n_clipped": res.n_clipped, "metrics": scalars,
        "sinkhorn_self": sinkhorn_self(res.trajectory, scene.dx).tolist() if ok else None,
    })


def model_identity(spec: str) -> str:
    """A solver spec with its model file (a path or a bundled model's name) replaced by the
    file's SHA-256; a spec without a model file is itself."""
    name, options = parse_spec(spec)
    if name in SOLVERS and name not in BUNDLED:
        return str(spec).strip()
    path = bundled_model_path(name) if name in BUNDLED else Path(name)
    path = path / "model.pt" if path.is_dir() else path
    digest = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else f"missing:{path}"
    return digest + "".join(f",{k}={v!r}" for k, v in sorted(options.items()))


def job_key(job: RunJob) -> dict:
    """What a finished member run must match to be reused: scene text, model (file hash), member,
    nudge, frames and the package version."""
    return {"scene": hashlib.sha256(job.scene_toml.encode()).hexdigest(), "model": model_identity(job.model),
            "member": job.member, "nudge": [job.nudge.scale, job.nudge.seed], "frames": job.frames,
            "nnsph": nnsph.__version__}


class RunMismatch(ValueError):
    """A run folder holds a finished run of another configuration, or files that do not agree."""


def _recorded_frames(path: Path) -> int | None:
    """Frames in a trajectory file (None if it cannot be read), without reading them."""
    try:
        with open_trajectory_file(path) as f:
            return int(f["times"].shape[0])
    except (OSError, KeyError):
        return None


def finished_run(job: RunJob) -> dict | None:
    """The recorded `run_info` of job.out_dir if it holds a finished run of the same `job_key`;
    None if it holds none (no run.json or no trajectory.h5: the member runs again).

    Raises `RunMismatch`, naming the folder or file, for a run of another key, and for a
    folder whose files cannot be trusted: a run.json that is not a record (unreadable, not
    JSON, without key and info; it is written atomically, so no interrupted run leaves one),
    or a trajectory.h5 that is unreadable or holds another number of frames than run.json
    records (a folder changed after its run). The returned info's "dir" is job.out_dir, so a
    moved or copied output folder scores its own runs.
    """
    folder = Path(job.out_dir)
    record, traj = folder / RUN_RECORD, folder / TRAJECTORY_FILE
    if not (record.is_file() and traj.is_file()):
        return None
    try:
        saved = json.loads(record.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunMismatch(f"{record}: not a readable run record ({type(exc).__name__}: {exc}); delete it to run "
                          "that member again, or use another output folder") from None
    if not (isinstance(saved, dict) and isinstance(saved.get("info"), dict)
            and isinstance(saved["info"].get("metrics"), dict)):
        raise RunMismatch(f"{record}: not a run record (expected an object with key and info); delete it to run "
                          "that member again, or use another output folder")
    if saved.get("key") != job_key(job):
        raise RunMismatch(f"{job.out_dir} holds a run of another configuration (scene, model file, member, nudge, "
                          f"frames or nnsph version differ; {record}); use another output folder")
    info = saved["info"]
    expected, found = info["metrics"].get("n_frames"), _recorded_frames(traj)
    if found is None or found != expected:
        held = "an unreadable trajectory" if found is None else f"{found} frames"
        raise RunMismatch(f"{job.out_dir}: {TRAJECTORY_FILE} holds {held}, {RUN_RECORD} records {expected} frames "
                          "(the folder changed after its run); use another output folder, or delete the folder "
                          "to run that member again")
    return {**info, "dir": str(folder)}


def run_member(job: RunJob, model: PressureModel | None = None, threads: int | None = 1,
               progress: bool = False) -> dict:
    """Run one member into DIR (scene.toml, trajectory.h5 written as the run goes), then write
    DIR/run.json (key and info); return its `run_info` with "dir": job.out_dir. With
    `job.resume`, a finished run of the same key is reused (`finished_run`).

    `model`: a built pressure model (for WCSPH's step) to use instead of building `job.model`;
    `threads`: Numba threads of the run (None: `nnsph.run.simulate`'s choice).
    """
    if job.resume and (info := finished_run(job)) is not None:
        return info
    scene = job_scene(job.scene_toml)
    res = simulate_member(scene, model if model is not None else job.model, job.member, job.nudge, job.frames,
                          threads, progress, solver_name=WCSPH if job.model == WCSPH else None, out_dir=job.out_dir)
    info = run_info(scene, res, res.solver, job.member)
    write_json(Path(job.out_dir) / RUN_RECORD, {"key": job_key(job), "info": info})
    return {**info, "dir": job.out_dir}


def score_pair(job: PairJob) -> dict:
    """`pair_metrics` of the two runs (and, with `job.series`, both runs' `run_metrics`)."""
    scene = job_scene(job.scene_toml)
    ref, model = read_trajectory(job.ref_dir), read_trajectory(job.model_dir)
    return score_trajectories(scene, ref, model, job.direction, job.self_ref, job.self_model, job.series)


def score_trajectories(scene: Scene, ref: Trajectory, model: Trajectory, direction: str, self_ref=None,
                       self_model=None, series: bool = False) -> dict:
    """{"pair": scalars, "series": ...}; series holds "reference", "model" (`run_metrics`),
    "chamfer", "position_mse" when asked for, and run scalars as "reference_scalars" /
    "model_scalars"."""
    solid = scene.solid_mask()
    sa, sb = (None if s is None else np.array([np.nan if v is None else v for v in s], dtype=float)
              for s in (self_ref, self_model))
    pair, pair_series = pair_metrics(ref, model, scene.dx, solid.shape, direction, SPHParams.from_scene(scene).m,
                                     sa, sb)
    out = {"pair": pair}
    if series:
        P = SPHParams.from_scene(scene)
        rs, rser = run_metrics(ref, P.rho0, P.h, P.m, solid, scene.dx, direction)
        ms, mser = run_metrics(model, P.rho0, P.h, P.m, solid, scene.dx, direction)
        out |= {"series": {"reference": rser, "model": mser, **pair_series},
                "reference_scalars": rs, "model_scalars": ms}
    return jsonable(out)


def spread(values: list) -> dict:
    """{"median", "min", "max", "values"} of the members' values; None-valued members (runs
    that cannot be rated) are left out, and all four are None when none is left."""
    vals = [v for v in values if v is not None]
    if not vals:
        return {"median": None, "min": None, "max": None, "values": list(values)}
    a = np.asarray(vals, dtype=float)
    return jsonable({"median": float(np.median(a)), "min": float(a.min()), "max": float(a.max()),
                     "values": list(values)})


def ensemble_block(reference: list[dict], model: list[dict], pairs: list[dict], floor_pairs: list[dict],
                   nudge: Nudge) -> dict:
    """The `ensemble` block of metrics.json.

    reference, model: `run_info` per member (member order); pairs: `score_pair` results of
    model member k against reference member k; floor_pairs: reference member i against j
    (i < j). Statistics leave out runs that are not ok ("failed" lists them).
    """
    K = len(model)
    floor = {k: spread([p["pair"][k] for p in floor_pairs])["median"] for k in PAIR_METRICS}
    return jsonable({
        "members": K,
        "nudge": nudge.record(K),
        "model": {k: spread([r["metrics"].get(k) for r in model]) for k in RUN_METRICS},
        "reference": {k: spread([r["metrics"].get(k) for r in reference]) for k in RUN_METRICS},
        "pair": {k: spread([p["pair"][k] for p in pairs]) for k in PAIR_METRICS},
        "noise_floor": floor,
        "noise_floor_pairs": len(floor_pairs),
        "noise_floor_spread": {k: spread([p["pair"][k] for p in floor_pairs]) for k in PAIR_METRICS},
        "status": {"model": [r["status"] for r in model], "reference": [r["status"] for r in reference]},
        "failed": {"model": [r["member"] for r in model if r["status"] != "ok"],
                   "reference": [r["member"] for r in reference if r["status"] != "ok"]},
    })


def floor_pairs_of(K: int) -> list[tuple[int, int]]:
    """Reference member pairs (i, j), i < j, whose distances make the noise floor."""
    return [(i, j) for i in range(K) for j in range(i + 1, K)]
