"""APIC quality on the thesis scenes: one APIC run and one WCSPH run per scene, the single-run
metrics (`nnsph.eval.metrics.run_metrics`), the cheap pair metrics, the bars that one member can
decide (`nnsph.eval.bars.quality_bars` with K = 1: floor bars against their absolute floors) and
a strip image per scene (WCSPH above, APIC below).

    python experiments/apic_quality.py [--scenes dam_break,resting_fluid] [--frames 300]
        [--out runs/apic_quality] [--opt volume=one_sided --opt transfer=flip] [--fresh-wcsph]

Writes OUT/<scene>/{apic,wcsph}/trajectory.h5 (the layout of `nnsph simulate`: fluid then
boundary particles, the same static attributes), OUT/<scene>/strip.png and OUT/quality.json,
and prints one table row per scene. WCSPH trajectories already in OUT are reused unless
--fresh-wcsph. NUMBA_NUM_THREADS sets the threads (1 keeps a shared machine usable).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from nnsph.apic.solver import APICOptions, APICSolver
from nnsph.eval.bars import quality_bars
from nnsph.eval.metrics import jsonable, pair_metrics, run_metrics
from nnsph.eval.single import flow_direction
from nnsph.io.atomic import write_json
from nnsph.io.trajectory import read_trajectory, write_trajectory
from nnsph.render import render_strip_rows
from nnsph.run import simulate, write_run
from nnsph.scene.config import load_scene
from nnsph.sph.params import SPHParams

SCENES = ("dam_break", "resting_fluid", "falling_fluid", "block_into_pool", "two_columns", "dam_break_wide",
          "docs/gridsim/scenes/dam_break_48x48.toml", "docs/gridsim/scenes/dam_break_128x64.toml")
SHOWN = ("late_speed", "volume_error_mean", "nn_distance_q05", "clamped_fraction", "ejected_fraction",
         "density_error_mean")



def run_frames(scene, frames=None, options=APICOptions(), initial=None, solver=None, threads=None):
    """(trajectory, solver, seconds of the frame loop) of an APIC run through the one frame loop."""
    res = simulate(scene, solver or APICSolver(scene, initial, options), frames=frames, progress=False,
                   threads=threads)
    return res.trajectory, res.solver, res.seconds

def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--frames", type=int, default=None, help="default: the scene's")
    ap.add_argument("--out", default="runs/apic_quality")
    ap.add_argument("--opt", action="append", default=[], help="APICOptions KEY=VALUE (JSON value)")
    ap.add_argument("--fresh-wcsph", action="store_true")
    args = ap.parse_args(argv)
    opts = {}
    for item in args.opt:
        k, val = item.split("=", 1)
        try:
            opts[k] = json.loads(val)
        except json.JSONDecodeError:
            opts[k] = val
    options = APICOptions(**opts)
    out = Path(args.out)
    rows = {}
    for name in args.scenes.split(","):
        scene = load_scene(name)
        frames = args.frames or scene.time.frames
        d = out / scene.name
        P, solid = SPHParams.from_scene(scene), scene.solid_mask()
        ref_file = d / "wcsph" / "trajectory.h5"
        if ref_file.exists() and not args.fresh_wcsph and read_trajectory(ref_file).n_frames == frames:
            ref, ref_s = read_trajectory(ref_file), None
        else:
            res = simulate(scene, frames=frames, progress=False)
            write_run(d / "wcsph", scene, res)
            ref, ref_s = res.trajectory, res.seconds
        traj, solver, sec = run_frames(scene, frames, options)
        (d / "apic").mkdir(parents=True, exist_ok=True)
        write_trajectory(d / "apic" / "trajectory.h5", traj)
        direction = flow_direction(ref)
        m_s, _ = run_metrics(traj, P.rho0, P.h, P.m, solid, scene.dx, direction)
        r_s, _ = run_metrics(ref, P.rho0, P.h, P.m, solid, scene.dx, direction)
        pair, _ = pair_metrics(ref, traj, scene.dx, scene.shape, direction, P.m)
        med = lambda s: {k: {"median": v} for k, v in s.items()}  # noqa: E731 - one member: the value
        bars = quality_bars({"model": med(m_s), "reference": med(r_s), "pair": med(pair), "noise_floor": {},
                             "status": {"model": [m_s["status"]]}})
        render_strip_rows([(ref, "WCSPH"), (traj, "APIC")], d / "strip.png", every=max(1, frames // 8),
                          title=f"{scene.name}: WCSPH (top) vs APIC ({options.transfer}, volume {options.volume})")
        rows[scene.name] = {"apic": m_s, "wcsph": r_s, "pair": pair, "bars": bars, "apic_seconds": sec,
                            "wcsph_seconds": ref_s, "apic_ms_per_frame": 1e3 * sec / max(frames - 1, 1),
                            "counters": solver.counters(), "frames": frames}
        failed = [b for b, v in bars.items() if v["pass"] is False]
        undecided = [b for b, v in bars.items() if v["pass"] is None]
        print(f"{scene.name:18s} " + " ".join(f"{k}={_f(m_s.get(k))}/{_f(r_s.get(k))}" for k in SHOWN)
              + f" late_y={_f(pair.get('late_profile_y'))} com={_f(pair.get('com_distance'))}"
              + f" | {1e3 * sec / max(frames - 1, 1):.2f} ms/frame steps={solver.steps}"
              + f" | fail: {','.join(failed) or '-'} undecided: {','.join(undecided) or '-'}", flush=True)
    write_json(out / "quality.json", jsonable({"options": options.model_dump(), "scenes": rows}), indent=1)


def _f(v) -> str:
    return "None" if v is None else (f"{v:.3g}" if isinstance(v, float) else str(v))


if __name__ == "__main__":
    main()
