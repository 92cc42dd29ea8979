"""Training-data generation (thesis Figure 4.1 "data generation", 4.1, 4.3.1, 5.1-5.3).

Each source simulation runs WCSPH; every recorded frame is turned into per-cell samples:
features (3x3 pseudo or actual pressure + 3x3 flags, `nnsph.grid.features.FEATURE_ORDER`) and
the ground-truth cell force (per-particle WCSPH pressure forces, walls included, splatted with
reverse bilinear weights). Cells whose nine pressures are all zero are dropped (4.3.1).

Augmentations (5.2): gravity multipliers change the simulation (gravity x k, same sound speed
as the unmultiplied scene, so the fluid really compresses more); rotations by 90 degree steps
are applied to the recorded grids and force vectors, which on a square grid equals simulating
the rotated scene (tests/test_generate.py shows it) and is 4x cheaper.

Every physical simulation is one Dask task writing one shard atomically; `resume` skips
shards already on disk. Each shard records the generation config fields that decide its data
(`generation_key`: name, frames, sources, augmentation, sample spec), their hash and the hash
of its scene, and `resume` refuses a folder whose shards were made otherwise, naming the
differing keys, before anything is written. Split: every (source, gravity multiplier, rotation) variation has its
own `sim` id, and the test set is whole variations (`nnsph.data.dataset.choose_test_sims`).
"""

from __future__ import annotations

import json
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import nnsph
from nnsph.data.config import (  # noqa: F401 (the config's names, re-exported: callers import them from here)
    Augment,
    GenerateConfig,
    GenerateConfigError,
    Source,
    Split,
    bundled_configs,
    load_config,
)
from nnsph.data.dataset import DatasetError, read_metadata, write_metadata, write_shard
from nnsph.data.frames import CHANNELS, LAYOUT, FrameGrids, write_frame_shard
from nnsph.data.resume import check_resume, generation_key, provenance, read_shard_info
from nnsph.grid.features import FEATURE_ORDER, GridWorkspace, active_cells, cell_features_at, flag_grid, \
    rotate_grid, rotate_vectors
from nnsph.pressure.wcsph import WCSPHPressure
from nnsph.run import simulate
from nnsph.scene.config import Scene, SceneError, load_scene, scene_from_dict, scene_to_toml
from nnsph.scene.generator import random_falling_scene, random_scene
from nnsph.scene.seeding import initial_fluid
from nnsph.simulation import make_simulation
from nnsph.sph.params import SPHParams


@dataclass(frozen=True)
class SimTask:
    """One physical simulation: the scene (TOML text, picklable), its variations and ids."""

    index: int
    scene_toml: str
    label: str
    seed: int | None
    gravity_multiplier: float
    rotations: tuple[int, ...]
    frames: int | None
    pressure_source: str
    p0: float
    sim_ids: tuple[int, ...]
    samples: str = "cells"
    position_noise: float = 0.0
    generation: str = "{}"  # JSON of the config's `generation_key`, recorded in the shard
    particles: bool = False  # also record fluid positions and velocities per frame

    @property
    def shard(self) -> str:
        return f"shard-{self.index:04d}.h5"


def _base_scenes(cfg: GenerateConfig) -> list[tuple[Scene, str, int | None]]:
    out = []
    for k, src in enumerate(cfg.source):
        if src.scene is not None:
            try:
                out.append((load_scene(src.scene), src.scene, None))
            except SceneError as err:
                raise GenerateConfigError(f"source[{k}].scene: {err}") from None
        elif src.random_falling is not None:
            for s in range(src.random_falling):
                seed = src.seed + s
                out.append((random_falling_scene(seed), f"random_falling_{seed}", seed))
        else:
            for s in range(src.random_scenes):
                seed = src.seed + s
                scene = random_scene(seed)
                out.append((scene, scene.name, seed))
    if cfg.fps is not None:
        out = [(_with_fps(scene, cfg.fps), label, seed) for scene, label, seed in out]
    return out


def _with_fps(scene: Scene, fps: float) -> Scene:
    d = scene.model_dump(mode="python")
    d["time"]["fps"] = float(fps)
    return scene_from_dict(d, source=f"{scene.name} at {fps:g} fps")


def _with_gravity(scene: Scene, mult: float) -> Scene:
    """Gravity x mult at the unmultiplied scene's sound speed (the fluid compresses more)."""
    d = scene.model_dump(mode="python")
    d["physics"]["sound_speed"] = scene.sound_speed()
    d["physics"]["gravity"] = [mult * g for g in scene.physics.gravity]
    if mult != 1.0:
        d["name"] = f"{scene.name}_g{mult:g}"
    return scene_from_dict(d, source=f"{scene.name} x gravity {mult:g}")


def plan(cfg: GenerateConfig, frames: int | None = None, samples: str | None = None) -> list[SimTask]:
    """Expand sources x gravity multipliers into tasks; rotations ride along in each task."""
    if samples is not None:
        cfg = cfg.model_copy(update={"samples": samples})
    generation = json.dumps(generation_key(cfg.model_dump(mode="json"), frames), sort_keys=True)
    bases = _base_scenes(cfg)
    p0 = bases[0][0].stiffness() if cfg.p0 == "auto" else float(cfg.p0)
    rotations = tuple(r // 90 for r in cfg.augment.rotations)
    if cfg.particles and (cfg.samples != "frames" or rotations != (0,)):
        raise GenerateConfigError("particles = true needs samples = \"frames\" and rotations = [0]")
    if any(r % 2 for r in rotations):
        for scene, label, _ in bases:
            if scene.shape[0] != scene.shape[1]:
                raise GenerateConfigError(f"rotations by 90/270 degrees need a square grid; {label} is "
                                          f"{scene.shape[0]} x {scene.shape[1]}")
    tasks = []
    for scene, label, seed in bases:
        for mult in cfg.augment.gravity_multipliers:
            i = len(tasks)
            ids = tuple(i * len(rotations) + r for r in range(len(rotations)))
            tasks.append(SimTask(i, scene_to_toml(_with_gravity(scene, mult)), label, seed, mult, rotations,
                                 frames or cfg.frames, cfg.pressure_source, p0, ids, cfg.samples,
                                 cfg.position_noise, generation, cfg.particles))
    return tasks


# ----------------------------------------------------------------------------- one simulation


class FrameFeatures:
    """Per-frame callback: grid features and ground truth of every active cell, all rotations."""

    def __init__(self, scene: Scene, task: SimTask, n: int):
        self.P = SPHParams.from_scene(scene)
        self.scene = scene
        self.ws = GridWorkspace(scene.shape, scene.dx, scene.h, n=n)
        self.flags = flag_grid(scene.solid_mask())
        self.task = task
        self.rng = np.random.default_rng(task.index)
        self.parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.p_max = 0.0
        self.f_max = 0.0

    def grids(self, sim) -> tuple[np.ndarray, np.ndarray]:
        """(pressure grid (nx, ny), force grid (nx, ny, 2)) of the current state."""
        P, ws = self.P, self.ws
        if self.task.pressure_source == "pseudo":
            p_grid = ws.pseudo_pressure_grid(sim.x, P.m, P.rho0, self.task.p0, P.gamma)
        else:
            p_grid = ws.pressure_grid(sim.x, sim.p)
        return p_grid, ws.forces_to_grid(sim.x, sim.f_p)

    def disturbed(self, sim):
        """The state with every particle displaced by N(0, position_noise^2) cells (kept inside the
        domain, out of solids), WCSPH density, pressure and forces recomputed there."""
        P = self.P
        x = sim.x + self.rng.normal(0.0, self.task.position_noise * P.dx, sim.x.shape)
        x = np.clip(x, 1e-6, [P.width - 1e-6, P.height - 1e-6])
        cell = np.floor(x / P.dx).astype(int)
        solid = self.scene.solid_mask()[cell[:, 0], cell[:, 1]]
        x[solid] = sim.x[solid]  # a displacement into a solid is undone
        d = make_simulation(self.scene, WCSPHPressure(), x0=x, v0=sim.v)
        d.prepare()
        return d

    def __call__(self, frame: int, sim) -> None:
        p_grid, f_grid = self.grids(self.disturbed(sim) if self.task.position_noise > 0 else sim)
        for r, sid in zip(self.task.rotations, self.task.sim_ids):
            pg = np.ascontiguousarray(rotate_grid(p_grid, r))
            fl = np.ascontiguousarray(rotate_grid(self.flags, r))
            fg = rotate_vectors(rotate_grid(f_grid, r), r).reshape(-1, 2)
            cells = active_cells(pg).copy()
            feats = np.empty((len(cells), len(FEATURE_ORDER)), np.float32)
            cell_features_at(pg, fl, cells, feats)
            targets = fg[cells].astype(np.float32)
            self.parts.append((feats, targets, np.full(len(cells), sid, np.int64), np.full(len(cells), frame, np.int64)))
            if len(cells):
                self.p_max = max(self.p_max, float(np.abs(feats[:, :9]).max()))
                self.f_max = max(self.f_max, float(np.sqrt((targets.astype(np.float64) ** 2).sum(1)).max()))

    def arrays(self):
        if not self.parts:
            z = np.zeros(0, np.int64)
            return np.zeros((0, len(FEATURE_ORDER)), np.float32), np.zeros((0, 2), np.float32), z, z
        return tuple(np.concatenate([p[k] for p in self.parts]) for k in range(4))


def run_task(task: SimTask, out_dir: str) -> dict:
    """Run one simulation and write its shard atomically; returns the shard's info."""

    scene = scene_from_dict(tomllib.loads(task.scene_toml), source=task.label)
    if task.samples == "frames":
        return _run_frame_task(task, scene, out_dir)
    collect = FrameFeatures(scene, task, len(initial_fluid(scene)[0]))
    res = simulate(scene, frames=task.frames, progress=False, on_frame=collect, threads=1)
    feats, targets, sim, frame = collect.arrays()
    info = {
        "file": task.shard, "scene": scene.name, "source": task.label, "seed": task.seed,
        "gravity_multiplier": task.gravity_multiplier, "rotations": [90 * r for r in task.rotations],
        "sim_ids": list(task.sim_ids), "frames": res.trajectory.n_frames, "samples": int(len(feats)),
        "pressure_max": collect.p_max, "force_max": collect.f_max, "status": res.status,
        "seconds": res.seconds, **provenance(task.generation, task.scene_toml),
    }
    write_shard(Path(out_dir) / task.shard, feats, targets, sim, frame, attrs={"info": json.dumps(info)})
    return info


def _run_frame_task(task: SimTask, scene: Scene, out_dir: str) -> dict:
    """`run_task` for whole-frame samples (`nnsph.data.frames`)."""
    collect = FrameGrids(scene, task, len(initial_fluid(scene)[0]))
    res = simulate(scene, frames=task.frames, progress=False, on_frame=collect, threads=1)
    arrays = collect.arrays()
    info = {
        "file": task.shard, "scene": scene.name, "source": task.label, "seed": task.seed,
        "gravity_multiplier": task.gravity_multiplier, "rotations": [90 * r for r in task.rotations],
        "sim_ids": list(task.sim_ids), "frames": res.trajectory.n_frames, "samples": collect.n_samples,
        "pressure_max": collect.p_max, "force_max": collect.f_max, "status": res.status,
        "seconds": res.seconds, "grid_shape": list(scene.shape), "particle_mass": collect.P.m, "dt": collect.P.dt,
        **provenance(task.generation, task.scene_toml),
    }
    attrs = {"info": json.dumps(info)}
    if task.particles:
        attrs["scene"] = task.scene_toml
    write_frame_shard(Path(out_dir) / task.shard, arrays, attrs=attrs)
    return info


# ----------------------------------------------------------------------------- orchestration


def generate(cfg: GenerateConfig, out_dir: str | os.PathLike, workers: int | None = None,
             scheduler: str | None = None, resume: bool = False, frames: int | None = None,
             progress: bool = True, samples: str | None = None) -> dict:
    """Run all simulations of `cfg` with Dask and write the dataset folder; returns its metadata.
    samples: "cells" or "frames" overrides the config's `samples`."""
    out = Path(out_dir)
    if samples is not None:
        cfg = cfg.model_copy(update={"samples": samples})
    tasks = plan(cfg, frames)
    if resume and out.is_dir():  # before anything is written
        check_resume(out, json.loads(tasks[0].generation), {t.shard: (t.label, t.scene_toml) for t in tasks})
    out.mkdir(parents=True, exist_ok=True)
    done: dict[int, dict] = {}
    if resume:
        for t in tasks:
            info = read_shard_info(out / t.shard)
            if info is not None and ("grid_shape" in info) == (t.samples == "frames"):  # same layout only
                done[t.index] = info
    elif any(out.glob("shard-*.h5")):
        raise DatasetError(f"{out}: already holds shards; pass --resume to continue, or choose an empty folder")
    todo = [t for t in tasks if t.index not in done]
    for info in _run_all(todo, str(out), workers, scheduler, progress, len(tasks), len(done)):
        done[info["file_index"]] = info
    infos = [done[t.index] for t in tasks]
    for i in infos:
        i.pop("file_index", None)
    meta = _metadata(cfg, tasks, infos)
    if not todo and resume:
        old = _existing_metadata(out)
        if old is not None and all(old.get(k) == meta.get(k) for k in DATA_KEYS):
            return old  # nothing new: keep the file, and with it the dataset hash models record
    write_metadata(out, meta)
    return meta


# what identifies the data of a dataset folder; "config" and "nnsph_version" may change with the
# package (a new config field with a default) without changing a byte of the data
DATA_KEYS = ("shards", "shards_info", "counts", "normalization", "feature_order", "grid", "split", "pressure_source")


def _existing_metadata(out: Path) -> dict | None:
    try:
        return read_metadata(out)
    except DatasetError:
        return None


def _run_all(todo, out, workers, scheduler, progress, n_total, n_done):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
        TimeRemainingColumn

    if not todo:
        return
    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("{task.fields[frames]} frames, {task.fields[rate]:.2f} sims/min"),
                   TimeElapsedColumn(), TimeRemainingColumn(), disable=not progress)
    import time

    t0 = time.perf_counter()
    with bar:
        job = bar.add_task("simulations", total=n_total, completed=n_done, frames=0, rate=0.0)
        frames_done = 0
        for k, info in enumerate(_execute(todo, out, workers, scheduler), 1):
            frames_done += info["frames"]
            rate = 60.0 * k / max(time.perf_counter() - t0, 1e-9)
            bar.update(job, advance=1, frames=frames_done, rate=rate)
            yield info


def _execute(todo, out, workers, scheduler):
    """Yield shard infos as simulations finish: in-process for workers == 0, else Dask."""
    if workers == 0 and scheduler is None:
        for t in todo:
            yield {**run_task(t, out), "file_index": t.index}
        return
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=40)
        client = Client(cluster)
    try:
        futures = {client.submit(run_task, t, out, pure=False, key=f"nnsph-sim-{t.index}-{os.getpid()}"): t
                   for t in todo}
        for fut in as_completed(futures):
            yield {**fut.result(), "file_index": futures[fut].index}
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _metadata(cfg: GenerateConfig, tasks: list[SimTask], infos: list[dict]) -> dict:
    scene0 = scene_from_dict(tomllib.loads(tasks[0].scene_toml))
    bad = [i for i in infos if i["status"] != "ok"]
    extra = {}
    if cfg.samples == "frames":

        extra = {"layout": LAYOUT, "channels": list(CHANNELS), "feature_order": list(CHANNELS),
                 "grid_shape": list(scene0.shape), "particle_mass": infos[0].get("particle_mass"),
                 "dt": infos[0].get("dt"),
                 "drop_rule": "none: whole frames (cells without particles have weight 0)"}
    return {
        "format": "nnsph-dataset", "format_version": 1, "nnsph_version": nnsph.__version__,
        "name": cfg.name,
        "config": cfg.model_dump(mode="json"),
        "feature_order": list(FEATURE_ORDER),
        "normalization": {"pressure_max": max([i["pressure_max"] for i in infos] + [0.0]) or 1.0,
                          "force_max": max([i["force_max"] for i in infos] + [0.0]) or 1.0},
        "counts": {"samples": int(sum(i["samples"] for i in infos)),
                   "sims": int(sum(len(i["sim_ids"]) for i in infos)),
                   "simulations_run": len(infos), "frames": int(sum(i["frames"] for i in infos)),
                   "failed_simulations": len(bad)},
        "shards": [i["file"] for i in infos],
        "shards_info": infos,
        "split": {k: v for k, v in cfg.split.model_dump(mode="json").items() if v is not None},
        "grid": {"cells": list(scene0.shape), "cell_size": scene0.dx},
        "cell_size": scene0.dx, "kernel": "cubic_spline", "support": 2.0 * scene0.h, "h": scene0.h,
        "pressure_source": cfg.pressure_source, "rest_density": scene0.physics.rest_density,
        "p0": tasks[0].p0, "gamma": scene0.physics.gamma,
        "drop_rule": "cells whose nine pressure features are all zero are dropped (thesis 4.3.1)",
        **extra,
    }
