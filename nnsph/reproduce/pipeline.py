"""The stages of `nnsph reproduce`, each skipped when its outputs exist and its key matches.

    datasets/model{1,2,3}   `nnsph generate thesis_model{1,2,3}`
    models/model{1,2,3}     `nnsph train` (300 epochs at full scale)
    eval/model{k}/{scene}   `nnsph evaluate` on falling_fluid, resting_fluid, dam_break
    datasets/cnn, models/cnn, eval/cnn/{scene}
                            the whole-field U-Net (thesis 8.2): `nnsph generate cnn_default
                            --samples frames`, `nnsph train --arch cnn`, the same evaluations
    bench.json              `nnsph bench dam_break` for every model (thesis Table 6.1)
    report.md               tables, cost curves, histograms, frame strips, discussion (`report`)

A stage's key (``stage.json``) is the hash of everything that decides its output: the generation
config (only the fields set away from their defaults), the frames, the training config, the
upstream stage's key.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from pathlib import Path

from rich.console import Console

from nnsph.data.generate import generate, load_config
from nnsph.eval.bench import bench, write_bench_json
from nnsph.eval.runs import evaluate
from nnsph.io.atomic import write_json
from nnsph.io.trajectory import read_trajectory
from nnsph.render import render_strip_pair
from nnsph.scene.config import load_scene
from nnsph.train.loop import config_to_json, fit
from nnsph.train.registry import architecture
from nnsph.reproduce.report import epochs_trained, fmt, read_json, write_report
from nnsph.reproduce.scales import ALL_MODELS, CNN, SCALES, SCENES, STRIP_EVERY


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _done(stage_dir: Path, key: dict) -> bool:
    """The stage finished under this key."""
    f = stage_dir / "stage.json"
    return f.exists() and json.loads(f.read_text()).get("key") == _hash(key)


def _config_key(cfg) -> dict:
    """A generation config as a stage key: only the fields set away from their defaults, so a
    package update that adds a default-valued field does not invalidate finished stages."""
    return cfg.model_dump(mode="json", exclude_defaults=True)


def _mark(stage_dir: Path, key: dict, extra: dict | None = None) -> None:
    stage_dir.mkdir(parents=True, exist_ok=True)
    write_json(stage_dir / "stage.json", {"key": _hash(key), "config": key, **(extra or {})}, indent=1, default=str)


def reproduce(out: Path, scale: str = "quick", resume: bool = False, workers: int | None = None,
              console: Console | None = None) -> Path:
    """Run every stage (skipping finished ones) and write out/report.md; returns its path."""
    console = console or Console()
    sc = SCALES[scale]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    train_jobs, eval_jobs = [], []
    for k, m in enumerate(ALL_MODELS, 1):
        ddir = out / "datasets" / m
        cfg, _ = load_config("cnn_default" if m == CNN else f"thesis_model{k}")
        key = {"config": _config_key(cfg), "frames": sc.data_frames}
        if not _done(ddir, key):
            console.rule(f"dataset {m}")
            generate(cfg, ddir, workers=workers, resume=resume or ddir.exists(), frames=sc.data_frames)
            _mark(ddir, key)
        mdir = out / "models" / m
        arch = "unet" if m == CNN else "mlp"
        tcfg = architecture(arch).config(epochs=sc.cnn_epochs if m == CNN else sc.epochs)
        mkey = {"dataset": key, "train": config_to_json(tcfg)}
        if not _done(mdir, mkey):
            train_jobs.append((str(ddir), str(mdir), arch, tcfg, mkey))
        for scene_name in SCENES:
            edir = out / "eval" / m / scene_name
            ekey = {"model": mkey, "scene": scene_name, "frames": sc.eval_frames, "video": sc.video}
            if not _done(edir, ekey):
                eval_jobs.append((scene_name, str(mdir), str(edir), sc.eval_frames, sc.video, ekey))
    # the trainings, then the evaluations, are independent of each other: run them side by side
    if train_jobs:
        console.rule(f"training {len(train_jobs)} model(s)")
    for job, res in _parallel(_train_job, train_jobs, workers, console):
        console.print(f"trained {job[1]}: {res.get('n_train', 0):,} samples, {res.get('seconds', 0) / 60:.1f} min, "
                      f"test cost {res.get('test_cost', float('nan')):.3e}")
    if eval_jobs:
        console.rule(f"evaluating {len(eval_jobs)} model/scene pair(s)")
    for job, res in _parallel(_eval_job, eval_jobs, workers, console):
        console.print(f"evaluated {job[2]}: front deviation {fmt(res['front_deviation'])}, "
                      f"mean compression {fmt(res['model']['density_error_mean'])}")
    bench_path = out / "bench.json"
    bkey = {"models": [read_json(out / "models" / m / "stage.json")["key"] for m in ALL_MODELS],
            "steps": sc.bench_steps}
    if not (bench_path.exists() and json.loads(bench_path.read_text()).get("key") == _hash(bkey)):
        console.rule("bench (thesis Table 6.1)")
        rows = {m: bench(load_scene("dam_break"), out / "models" / m, steps=sc.bench_steps) for m in ALL_MODELS}
        write_bench_json(bench_path, {"key": _hash(bkey), "rows": rows})
    report = write_report(out, sc)
    console.print(f"reproduction ({scale}) done in {time.perf_counter() - t_start:.0f} s: {report}")
    return report


def _train_job(ddir: str, mdir: str, arch_name: str, tcfg, key: dict) -> dict:
    m = Path(mdir)
    old = read_json(m / "stage.json")
    if old and (m / "model.pt").exists() and epochs_trained(m) >= tcfg.epochs:
        # a finished, longer training of the same data (e.g. full scale) serves a shorter scale
        info = {k: old[k] for k in ("seconds", "samples_per_s", "n_train", "n_test", "test_cost", "test_force_rel")
                if k in old}
    else:
        res = fit(architecture(arch_name), ddir, mdir, tcfg, or_start=True, show_progress=False, threads=1)
        info = {"seconds": res.seconds, "samples_per_s": res.samples_per_s, "n_train": res.n_train,
                "n_test": res.n_test, "test_cost": res.test_cost}
        if "test_force_rel" in res.history[-1]:
            info["test_force_rel"] = res.history[-1]["test_force_rel"]
    _mark(m, key, info)
    return info


def _eval_job(scene_name: str, mdir: str, edir: str, frames, video: bool, key: dict) -> dict:
    e = Path(edir)
    if e.exists():
        shutil.rmtree(e)
    scene = load_scene(scene_name)
    report = evaluate(scene, str(mdir), e, frames=frames, video=video, progress=False, threads=1)
    _strip(e, scene_name)
    _mark(e, key)
    return report


def _parallel(fn, jobs: list[tuple], workers: int | None, console: Console):
    """Yield (job, result) as `fn(*job)` finishes: a local Dask cluster of single-threaded
    processes (in-process when workers == 0 or there is one job)."""
    if not jobs:
        return
    if workers == 0 or len(jobs) == 1:
        for job in jobs:
            yield job, fn(*job)
        return
    from dask.distributed import Client, LocalCluster, as_completed  # only when jobs run in parallel

    n = min(len(jobs), workers or os.cpu_count() or 1)
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=40) as cluster, Client(cluster) as client:
        futures = {client.submit(fn, *job, pure=False): job for job in jobs}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()


def _strip(edir: Path, scene_name: str) -> Path:
    """Frame strip WCSPH above, model below, at the thesis's frame spacing."""
    a = read_trajectory(edir / "wcsph" / "trajectory.h5")
    b = read_trajectory(edir / "neural" / "trajectory.h5")
    every = STRIP_EVERY[scene_name]
    if a.n_frames <= every * 2:
        every = max(1, (a.n_frames - 1) // 7)
    return render_strip_pair(a, b, edir / "strip.png", every=every, max_panels=8, labels=("WCSPH", "model"))
