"""`nnsph evaluate`: WCSPH and a model from the same initial states, with metrics, bars, plots,
strips, video.

One member (the default) is the plain pair of runs. K members run K WCSPH and K model runs
from nudged initial states (`nnsph.eval.ensemble`), side by side in worker processes, and
metrics.json gains the `ensemble` block (median, min, max per metric; WCSPH's noise floor).
Every evaluation gets the `bars` block (`nnsph.eval.bars`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from nnsph.eval.bars import quality_bars
from nnsph.eval.ensemble import (
    Nudge,
    RunJob,
    ensemble_block,
    floor_pairs_of,
    pair_job,
    run_member,
    score_pair,
)
from nnsph.eval.parallel import Workers
from nnsph.eval.single import flow_direction
from nnsph.io.atomic import save_figure, write_json
from nnsph.io.trajectory import read_trajectory
from nnsph.pressure.base import PressureModel
from nnsph.factory import WCSPH
from nnsph.render import render_side_by_side, render_strip_pair
from nnsph.scene.config import Scene, scene_to_toml

STRIP_EVERY = 40  # thesis Figures 5.3-5.5: every 40th frame
STRIP_PANELS = 8


def plot_series(report: dict, out_dir: Path, labels=("WCSPH", "neural")) -> list[Path]:
    """kinetic_energy.png, front_position.png, density_error.png: both runs per frame vs time."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    runs = [report["series"]["reference"], report["series"]["model"]]
    panels = (("kinetic_energy", "kinetic energy [mass length$^2$/s$^2$]", ("kinetic_energy",)),
              ("front_position", "front position [length]", ("front_position",)),
              ("density_error", "compression max(rho/rho0 - 1, 0)", ("density_error_mean", "density_error_max")))
    paths = []
    for name, ylabel, keys in panels:
        fig = Figure(figsize=(6.0, 3.6), dpi=100)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        for series, label, color in zip(runs, labels, ("C0", "C3")):
            t = np.asarray(series["times"], dtype=float)
            for key, style in zip(keys, ("-", "--")):
                y = np.asarray([np.nan if v is None else v for v in series[key]], dtype=float)
                suffix = "" if len(keys) == 1 else f" ({key.rsplit('_', 1)[1]})"
                ax.plot(t, y, style, color=color, label=label + suffix)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel)
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        paths.append(save_figure(fig, out_dir / f"{name}.png"))
    return paths


def member_dirs(out: Path, k: int) -> tuple[Path, Path]:
    """(WCSPH, model) run folders of member k: out/wcsph, out/neural for member 0, else
    out/members/k/wcsph, out/members/k/neural."""
    base = out if k == 0 else out / "members" / str(k)
    return base / "wcsph", base / "neural"


def strip_every(n_frames: int) -> int:
    """Every 40th frame (the thesis's strips), or fewer frames apart so a short run fills the strip."""
    if n_frames > STRIP_EVERY * (STRIP_PANELS - 1):
        return STRIP_EVERY
    return max(1, math.ceil((n_frames - 1) / (STRIP_PANELS - 1)))


def evaluate(scene: Scene, model: str | PressureModel, out_dir=Path("eval"), frames: int | None = None,
             threads: int | None = None, progress: bool = True, video: bool = True, ensemble: int = 1,
             nudge: Nudge = Nudge(), workers: int | None = None, model_spec: str | None = None) -> dict:
    """Run WCSPH and `model` (a solver spec, `nnsph.factory`, or a built pressure model for
    WCSPH's step) from the scene's initial state and write into out_dir:

    wcsph/ and neural/ (scene.toml + trajectory.h5) of member 0, members/k/ of the others,
    metrics.json, kinetic_energy.png, front_position.png, density_error.png, strip_pair.png
    and (video) side_by_side.mp4, all of member 0.

    ensemble: members K. With K > 1 every member builds its own solver by the factory from
    `model_spec` (default: the spec `model`, or a built model's source) and the 2K runs, then the pair scores,
    go to `workers` processes (default one per core; 0: here, in turn), one Numba thread
    each. Returns the metrics report (as written): member 0's metrics at the top level (the
    plain pair of runs), "ensemble", "bars" and "run" (solver names, statuses, steps/s, fluid
    count, model path, notes, the files written).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    toml = scene_to_toml(scene)
    K = int(ensemble)
    if K < 1:
        raise ValueError(f"ensemble must be at least 1, got {ensemble}")
    built = model if isinstance(model, PressureModel) else None
    spec = str(model_spec if model_spec is not None else (built.source if built is not None else model))
    jobs = [RunJob(toml, name, k, str(d), nudge, frames)
            for k in range(K) for name, d in zip((WCSPH, spec), member_dirs(out, k))]
    with Workers(0 if K == 1 else workers) as pool:
        if K == 1:  # the plain pair: here, with the given model instance
            infos = [run_member(jobs[0], None, threads, progress), run_member(jobs[1], built, threads, progress)]
        else:
            done = dict(pool.map(run_member, jobs, "ensemble runs", progress))
            infos = [done[j] for j in jobs]
        ref_infos, model_infos = infos[0::2], infos[1::2]
        ref0 = read_trajectory(member_dirs(out, 0)[0])
        direction = flow_direction(ref0)
        pair_jobs = [pair_job(toml, ref_infos[k], model_infos[k], direction, k == 0) for k in range(K)]
        floor_jobs = [pair_job(toml, ref_infos[i], ref_infos[j], direction) for i, j in floor_pairs_of(K)]
        scored = dict(pool.map(score_pair, pair_jobs + floor_jobs, "ensemble scores", progress and K > 1))
    pairs, floors = [scored[j] for j in pair_jobs], [scored[j] for j in floor_jobs]
    first = pairs[0]
    report = {"reference": first["reference_scalars"], "model": first["model_scalars"], **first["pair"],
              "direction": direction, "series": first["series"]}
    report["ensemble"] = ensemble_block(ref_infos, model_infos, pairs, floors, nudge)
    report["bars"] = quality_bars(report["ensemble"])
    label = model_infos[0]["solver"]
    files = [Path(member_dirs(out, 0)[0]) / "trajectory.h5", Path(member_dirs(out, 0)[1]) / "trajectory.h5"]
    files += plot_series(report, out, labels=("WCSPH", label))
    model0 = read_trajectory(member_dirs(out, 0)[1])
    drawable = ref0.n_frames > 0 and model0.n_frames > 0  # a run stopped at frame 0 has nothing to draw
    if drawable:
        files.append(render_strip_pair(ref0, model0, out / "strip_pair.png", every=strip_every(ref0.n_frames),
                                       max_panels=STRIP_PANELS, labels=("WCSPH", label)))
    if video and drawable:
        files.append(render_side_by_side(ref0, model0, out / "side_by_side.mp4", labels=("WCSPH", label),
                                         fps=scene.time.fps, progress=progress))
    files.append(out / "metrics.json")
    report["run"] = {
        "scene": scene.name,
        "model": model_infos[0]["source"],
        "solver": label,
        "n_fluid": int(ref0.fluid.sum()),
        "notes": list(model_infos[0]["notes"]),
        "reference": _run_entry(ref_infos[0]),
        "model_run": _run_entry(model_infos[0]),
        "members": [{"member": k, "reference": _run_entry(ref_infos[k]), "model_run": _run_entry(model_infos[k])}
                    for k in range(K)],
        "files": [str(p) for p in files],
    }
    write_json(out / "metrics.json", report)
    return report


def failed_runs(report: dict) -> list[str]:
    """'member k solver: status' for every run of the report that is not ok."""
    out = []
    for m in report["run"]["members"]:
        for side, name in (("reference", "WCSPH"), ("model_run", report["run"]["solver"])):
            if m[side]["status"] != "ok":
                out.append(f"member {m['member']} {name}: {m[side]['status']}")
    return out


def _run_entry(info: dict) -> dict:
    return {k: info[k] for k in ("status", "steps", "steps_per_s", "seconds", "n_clipped", "dir")}

