"""`nnsph evaluate`: WCSPH and a model from the same initial state, with metrics, plots, strips, video.

Writes both trajectories, metrics.json (`nnsph.eval.metrics.evaluate_pair`, its names kept,
plus a "run" section), per-frame plots, a side-by-side video and a strip pair.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from nnsph.eval.metrics import evaluate_pair
from nnsph.io.atomic import save_figure, write_json
from nnsph.pressure.base import PressureModel
from nnsph.pressure.wcsph import WCSPHPressure
from nnsph.render import render_side_by_side, render_strip_pair
from nnsph.run import simulate
from nnsph.scene.config import Scene
from nnsph.sph.params import SPHParams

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


def evaluate(scene: Scene, pressure_model: PressureModel, out_dir=Path("eval"), frames: int | None = None,
             threads: int | None = None, progress: bool = True, video: bool = True) -> dict:
    """Run WCSPH and `pressure_model` (`nnsph.pressure.factory.pressure_model` builds one by
    name) from the scene's initial state and write into out_dir:

    wcsph/ and neural/ (scene.toml + trajectory.h5), metrics.json, kinetic_energy.png,
    front_position.png, density_error.png, strip_pair.png and (video) side_by_side.mp4.
    Returns the metrics report (as written) with "run": solver names, statuses, steps/s,
    fluid count, model path, notes and the files written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ref = simulate(scene, WCSPHPressure(), frames=frames, progress=progress, solver_name="wcsph", threads=threads,
                   out_dir=out / "wcsph")  # frames appended as they come (kept if interrupted)
    res = simulate(scene, pressure_model, frames=frames, progress=progress, threads=threads, out_dir=out / "neural")
    files = [ref.path, res.path]
    P = SPHParams.from_scene(scene)
    report = evaluate_pair(ref.trajectory, res.trajectory, P.rho0, P.h, P.m, solid=scene.solid_mask(),
                           cell_size=scene.dx)
    files += plot_series(report, out, labels=("WCSPH", pressure_model.name))
    n = ref.trajectory.n_frames
    every = STRIP_EVERY if n > STRIP_EVERY * (STRIP_PANELS - 1) else max(1, math.ceil((n - 1) / (STRIP_PANELS - 1)))
    files.append(render_strip_pair(ref.trajectory, res.trajectory, out / "strip_pair.png", every=every,
                                   max_panels=STRIP_PANELS, labels=("WCSPH", pressure_model.name)))
    if video:
        files.append(render_side_by_side(ref.trajectory, res.trajectory, out / "side_by_side.mp4",
                                         labels=("WCSPH", pressure_model.name), fps=scene.time.fps,
                                         progress=progress))
    files.append(out / "metrics.json")
    report["run"] = {
        "scene": scene.name,
        "model": pressure_model.source,
        "solver": pressure_model.name,
        "n_fluid": int(ref.trajectory.fluid.sum()),
        "notes": list(pressure_model.notes),
        "reference": {"status": ref.status, "steps": ref.steps, "steps_per_s": ref.steps_per_s,
                      "n_clipped": ref.n_clipped},
        "model_run": {"status": res.status, "steps": res.steps, "steps_per_s": res.steps_per_s,
                      "n_clipped": res.n_clipped},
        "files": [str(p) for p in files],
    }
    write_json(out / "metrics.json", report)
    return report
