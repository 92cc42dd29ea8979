"""Error budget of a grid-force model (issues 7, 8): how wrong may the predicted cell forces be?

The oracle (`--model oracle`: the exact WCSPH forces of the current state through the grid round
trip) is what a perfect per-cell network would give. This trial blends it with a learned model,

    f_i = (1 - lam) f_i^oracle + lam f_i^model,

both computed from the same state every step, so the force error is lam times the model's.
Each blend runs the thesis's three test scenes against WCSPH (`nnsph evaluate`), and the
quality bars of issue 6 are checked per lam. Printed per run: the measured force error over
the run, e_rel = sum_i |f_i - f_i^oracle| / sum_i |f_i^oracle| (all steps, all fluid particles).

    python validation/error_budget.py [--model bundled] [--lams 0,0.1,0.25,0.5,1] [--frames 300]
                                      [--out validation/results/error_budget]

Writes OUT/error_budget.json and OUT/error_budget.md; each evaluation under OUT/runs/.

`--order` adds, per run (and for WCSPH and `--model grid_eos` on the same scenes), what the
compression metric sees: the mean SPH-summation compression (`density_error_mean`, h = dx)
against the compression of the B-spline grid density (cubic, partition of unity: a lattice at
any offset reads exactly rest, so it measures volume, not arrangement), and the 5% / 50%
quantiles of the nearest-neighbour distance, frames 100-299 every 10th.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from nnsph.eval.metrics import sph_density
from nnsph.grid.bspline import density_bspline, interp_bspline, make_scratch
from nnsph.io.atomic import write_json, write_text
from nnsph.io.trajectory import read_trajectory
from nnsph.neural.evaluate import evaluate
from nnsph.neural.pressure import OraclePressure, neural_pressure_model
from nnsph.scene.config import load_scene

SCENES = ("dam_break", "resting_fluid", "falling_fluid")

# sibling scripts: `python validation/NAME.py` puts validation/ on sys.path
import model_comparison


class BlendPressure:
    """`PressureModel`: (1 - lam) oracle + lam model, from the same state; tracks the force error."""

    fuses_viscosity = False

    def __init__(self, scene, model_dir, lam: float):
        self.oracle = OraclePressure(scene)
        self.learned = neural_pressure_model(scene, None if model_dir == "bundled" else model_dir)
        self.lam = float(lam)
        self.name = f"blend {lam:g}"
        self.model = type("M", (), {"path": f"blend({lam:g}, {model_dir})"})
        self.notes = list(getattr(self.learned, "notes", []))
        self.f_o = self.f_m = None
        self.err = 0.0
        self.norm = 0.0

    def __call__(self, sim, rho_out, p_out, f_out, a_out):
        if self.f_o is None or self.f_o.shape != f_out.shape:
            self.f_o, self.f_m = np.zeros_like(f_out), np.zeros_like(f_out)
            self.rho_m, self.p_m = np.zeros_like(rho_out), np.zeros_like(p_out)
        self.oracle(sim, rho_out, p_out, self.f_o, a_out)        # rho_out, p_out: WCSPH's
        if self.lam > 0.0:
            self.learned(sim, self.rho_m, self.p_m, self.f_m, a_out)
        else:
            self.f_m[:] = self.f_o
        np.multiply(self.f_o, 1.0 - self.lam, out=f_out)
        f_out += self.lam * self.f_m
        self.err += float(np.abs(f_out - self.f_o).sum())
        self.norm += float(np.abs(self.f_o).sum())

    @property
    def e_rel(self) -> float:
        return self.err / self.norm if self.norm > 0 else float("nan")


def order_stats(traj_path: Path, m: float, dx: float, shape, rho0: float, first: int = 100, every: int = 10) -> dict:
    """SPH vs grid (volume) compression and nearest-neighbour distances of one run (module doc)."""
    tr = read_trajectory(traj_path)
    fl = tr.kinds == 0
    grid, scratch = np.zeros(shape), make_scratch(shape)
    sph, vol, nn = [], [], []
    for k in range(min(first, tr.n_frames - 1), tr.n_frames, every):
        x = np.ascontiguousarray(tr.positions[k])
        sph.append(np.maximum(sph_density(x, m, dx)[fl] / rho0 - 1.0, 0.0))
        density_bspline(x, m, dx, grid, scratch, 3)
        g = np.empty(int(fl.sum()))
        interp_bspline(grid, dx, np.ascontiguousarray(x[fl]), g, 3)
        vol.append(np.maximum(g / (m / dx**2) - 1.0, 0.0))
        xf = x[fl]
        d2 = ((xf[:, None, :] - x[None, :, :]) ** 2).sum(-1)
        d2[d2 == 0.0] = np.inf
        nn.append(np.sqrt(d2.min(axis=1)) / dx)
    sph, vol, nn = np.concatenate(sph), np.concatenate(vol), np.concatenate(nn)
    return {"sph_compression": float(sph.mean()), "grid_compression": float(vol.mean()),
            "nn_p5": float(np.quantile(nn, 0.05)), "nn_p50": float(np.quantile(nn, 0.5))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="bundled", help='learned model folder, or "bundled"')
    ap.add_argument("--lams", default="0,0.1,0.25,0.5,1")
    ap.add_argument("--frames", type=int, default=None, help="frames per run (default: the scenes' 300)")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", default="validation/results/error_budget")
    ap.add_argument("--order", action="store_true", help="add the arrangement analysis (module doc)")
    ap.add_argument("--reuse", action="store_true", help="take the blend runs from OUT/error_budget.json, run only --order")
    a = ap.parse_args()
    out = Path(a.out)
    lams = [float(v) for v in a.lams.split(",")]
    rows = {}
    if a.reuse:  # the blends of an earlier run in OUT
        rows = json.loads((out / "error_budget.json").read_text())["rows"]
        lams = [r["lam"] for r in rows.values()]
    for lam in [] if a.reuse else lams:
        per_scene, errs = {}, {}
        for name in SCENES:
            scene = load_scene(name)
            blend = BlendPressure(scene, a.model, lam)
            t0 = time.perf_counter()
            rep = evaluate(scene, blend, out / "runs" / f"lam{lam:g}" / name, frames=a.frames, threads=a.threads,
                           progress=False, video=False)
            per_scene[name] = model_comparison._row(rep)
            errs[name] = blend.e_rel
            m = rep["model"]
            print(f"lam {lam:g} {name}: e_rel {blend.e_rel:.3f}  compression {m['density_error_mean']:.3g} "
                  f"(WCSPH {rep['reference']['density_error_mean']:.3g})  rest_speed {m['rest_speed']:.3g}  "
                  f"front {rep['front_deviation']:.3f}  ejected {m['ejected_fraction']:.3f}  "
                  f"[{time.perf_counter() - t0:.0f} s]", flush=True)
        bars = model_comparison.quality_bars(per_scene)
        rows[f"{lam:g}"] = {"lam": lam, "e_rel": errs, "scenes": per_scene,
                            "bars": {k: {"value": v, "limit": lim, "passed": bool(ok)} for k, (v, lim, ok) in bars.items()}}
    order = {}
    if a.order:
        from nnsph.sph.solver import SPHParams

        for name in SCENES:
            scene = load_scene(name)
            evaluate(scene, "grid_eos", out / "runs" / "grid_eos" / name, frames=a.frames, threads=a.threads,
                     progress=False, video=False)
            P = SPHParams.from_scene(scene)
            runs = {"WCSPH": out / "runs" / f"lam{lams[0]:g}" / name / "wcsph",
                    **{f"lam {k}": out / "runs" / f"lam{k}" / name / "neural" for k in rows},
                    "grid_eos": out / "runs" / "grid_eos" / name / "neural"}
            order[name] = {k: order_stats(d / "trajectory.h5", P.m, scene.dx, scene.shape, P.rho0)
                           for k, d in runs.items()}
            for k, v in order[name].items():
                print(f"{name} {k}: " + "  ".join(f"{q} {x:.3g}" for q, x in v.items()), flush=True)
    write_json(out / "error_budget.json", {"model": a.model, "frames": a.frames, "rows": rows, "order": order})
    bar_names = list(next(iter(rows.values()))["bars"])
    md = ["| lam | e_rel dam / rest / fall | " + " | ".join(bar_names) + " |", "|---|---|" + "---|" * len(bar_names)]
    for k, r in rows.items():
        cells = [f"{r['bars'][b]['value']:.3g}{'' if r['bars'][b]['passed'] else ' (x)'}" for b in bar_names]
        md.append(f"| {k} | " + " / ".join(f"{r['e_rel'][s]:.3f}" for s in SCENES) + " | " + " | ".join(cells) + " |")
    limits = " | ".join(f"{next(iter(rows.values()))['bars'][b]['limit']:.3g}" for b in bar_names)
    md.append("| limit | | " + limits + " |")
    if order:
        md += ["", "| scene | run | SPH compression | grid (volume) compression | nn distance 5% | 50% |",
               "|---|---|---|---|---|---|"]
        md += [f"| {sn} | {k} | {v['sph_compression']:.3g} | {v['grid_compression']:.3g} | {v['nn_p5']:.3f} | "
               f"{v['nn_p50']:.3f} |" for sn, runs in order.items() for k, v in runs.items()]
    write_text(out / "error_budget.md", f"Error budget, model {a.model} ((x): bar missed)\n\n" + "\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
