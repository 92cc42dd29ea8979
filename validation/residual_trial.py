"""Can grid features predict what the grid EOS misses? (issue 7; `docs/ablation/error_budget.md`)

The error budget says: the grid-EOS force plus half of the oracle's residual (WCSPH's force
minus the grid EOS's, through the grid) passes the compression bar, a quarter does not. This
trial measures, one step ahead on WCSPH states, how much of that residual a network can
predict from grid features:

- data: the thesis model 3 recipe (resting pool at gravity x1 / x5 / x15, four rotations,
  `feature_ablation.build_grids`), at the grid-EOS model's own states (its runs, each frame
  labelled by WCSPH at its positions; `--states wcsph`: WCSPH's runs); per frame the cell residual
  R_c = F_c^WCSPH - F_c^gridEOS, both per-particle forces splatted with the targets' reverse
  bilinear weights (`GridWorkspace.forces_to_grid`);
- features: the ablation's best set (b3wp 5x5 pseudo pressure, flags and density, 3x3 weight
  sum; 84) and the thesis's 3x3 pseudo pressure + flags (18), standardised;
- network: 3 x 20 tanh, 15 epochs, 1.5M training cells; frames >= 75% of each run held out.

Reported on the held-out cells: the share of the residual's variance explained,
R^2 = 1 - sum |R - R^|^2 / sum |R - mean R|^2, and the share of the WCSPH cell force's
variance the grid-EOS cell force explains.

    python validation/residual_trial.py [--states grid_eos|wcsph] [--frames 300] [--epochs 15]
                                        [--out validation/results/residual]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

# sibling scripts: `python validation/NAME.py` puts validation/ on sys.path
import feature_rollout_trial as frt
import numpy as np

from nnsph.grid.features import GridWorkspace
from nnsph.io.atomic import write_json
from nnsph.neural.evaluate import evaluate
from nnsph.neural.grid_pressure import GridEOSPressure, eos_on_grid
from nnsph.scene.config import load_scene
from nnsph.sph.solver import SPHParams

fa = frt.fa

SETS = {"thesis 3x3, std": ("thesis", 1, []), "b3wp 5x5 + rho + wsum": ("b3wp", 2, [("rho", 2), ("wsum", 1)])}


def grid_eos_states(frames: int):
    """Like `feature_ablation.simulate_all`, but the states are the grid-EOS model's own run
    (on-policy), each labelled with WCSPH's density, pressure and forces at its positions."""
    from nnsph.data.generate import _with_gravity
    from nnsph.run import simulate
    from nnsph.sph.solver import WCSPHPressure, make_simulation

    base = load_scene("resting_fluid")
    out = []
    for g in (1.0, 5.0, 15.0):
        scene = _with_gravity(base, g)
        rec = {"x": [], "f": [], "p": [], "xb": None}

        def cb(frame, sim, rec=rec, scene=scene):
            wc = make_simulation(scene, WCSPHPressure(), x0=sim.x, v0=sim.v)
            wc.prepare()
            rec["x"].append(wc.x.copy())
            rec["f"].append(wc.f_p.copy())
            rec["p"].append(wc.p.copy())
            if rec["xb"] is None:
                rec["xb"] = wc.xb.copy()

        res = simulate(scene, GridEOSPressure(scene), frames=frames, progress=False, on_frame=cb, threads=1)
        if not res.ok:
            raise SystemExit(f"grid EOS run at gravity x{g}: {res.status}")
        out.append({"gravity": g, "scene": scene, "seconds": res.seconds, **rec})
    return out


def grid_eos_cell_forces(sims, scene) -> np.ndarray:
    """Grid-EOS per-particle forces of every recorded frame, splatted to the cells [S, nx, ny, 2]."""
    model = GridEOSPressure(scene)
    ws = GridWorkspace(scene.shape, scene.dx, scene.h)
    out = []
    for s in sims:
        xb = np.ascontiguousarray(s["xb"])
        for x in s["x"]:
            x = np.ascontiguousarray(x)
            rho = model.density_grid(x, xb)
            eos_on_grid(rho, model.rho_rest, model.P.B, model.P.gamma, model.rho_scale, model.p, model.phi)
            f = np.empty_like(x)
            model.forces(x, rho, np.empty(len(x)), np.empty(len(x)), f)
            out.append(ws.forces_to_grid(x, f).copy())
    return np.stack(out)


class ResidualPressure:
    """`PressureModel`: the grid-EOS force plus a network's residual cell forces, interpolated
    bilinearly to the particles (`feature_rollout_trial.TrialPressure` for the residual)."""

    fuses_viscosity = False

    def __init__(self, scene, model):
        self.geos = GridEOSPressure(scene)
        self.res = frt.TrialPressure(scene, model)
        self.name = "grid_eos + residual (" + model.name + ")"
        self.model = type("M", (), {"path": self.name})
        self.notes = []
        self.f = None

    def __call__(self, sim, rho_out, p_out, f_out, a_out):
        if self.f is None or self.f.shape != f_out.shape:
            self.f, self.r, self.q = np.zeros_like(f_out), np.zeros_like(rho_out), np.zeros_like(p_out)
        self.geos(sim, rho_out, p_out, f_out, a_out)
        self.res(sim, self.r, self.q, self.f, a_out)
        f_out += self.f


def r2(y: np.ndarray, yh: np.ndarray) -> float:
    return float(1.0 - ((y - yh) ** 2).sum() / ((y - y.mean(0)) ** 2).sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--max-train", type=int, default=1_500_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--states", default="grid_eos", choices=["grid_eos", "wcsph"],
                    help="whose states: the grid-EOS model's own runs labelled by WCSPH (on-policy, default), "
                         "or WCSPH's")
    ap.add_argument("--eval-frames", type=int, default=None)
    ap.add_argument("--rollouts", action="store_true",
                    help="also run grid EOS + predicted residual on the three thesis and three held-out scenes")
    ap.add_argument("--out", default="validation/results/residual")
    a = ap.parse_args()
    base = load_scene("resting_fluid")
    P, p0 = SPHParams.from_scene(base), base.stiffness()
    t0 = time.perf_counter()
    sims = fa.simulate_all((1.0, 5.0, 15.0), a.frames) if a.states == "wcsph" else grid_eos_states(a.frames)
    grids, mg, mf, _ = fa.build_grids(sims, P, p0)
    grids["geos"] = grid_eos_cell_forces(sims, base)
    del sims
    print(f"data: {len(mf)} frames ({time.perf_counter() - t0:.0f} s)", flush=True)
    s, i, j = np.nonzero(fa._neigh3_any(grids["count"]))
    s, i, j = np.repeat(s, 4), np.repeat(i, 4), np.repeat(j, 4)
    k = np.tile(np.arange(4), len(s) // 4)
    rng = np.random.default_rng(a.seed)
    tr = np.flatnonzero(mf[s] < int(0.7 * a.frames))
    te = np.flatnonzero(mf[s] >= int(math.ceil(0.75 * a.frames)))
    tr = np.sort(rng.choice(tr, min(a.max_train, len(tr)), replace=False))
    te = np.sort(rng.choice(te, min(a.max_train // 4, len(te)), replace=False))
    ga_tr, ga_te = fa.Gatherer(s[tr], k[tr], i[tr], j[tr]), fa.Gatherer(s[te], k[te], i[te], j[te])
    F, Ft = ga_tr.vec(grids["force"]), ga_te.vec(grids["force"])
    G, Gt = ga_tr.vec(grids["geos"]), ga_te.vec(grids["geos"])
    R, Rt = F - G, Ft - Gt
    res = {"grid_eos_r2_of_wcsph_force": r2(Ft, Gt), "residual_variance_share": float(((Rt - Rt.mean(0)) ** 2).sum()
                                                                                    / ((Ft - Ft.mean(0)) ** 2).sum()),
           "sets": {}}
    print(f"grid EOS cell force explains {res['grid_eos_r2_of_wcsph_force']:.3f} of the WCSPH cell force's variance; "
          f"the residual holds {res['residual_variance_share']:.3f} of it", flush=True)
    import torch

    for name, (transfer, R_, extras) in SETS.items():
        torch.manual_seed(a.seed)
        X = frt.features(ga_tr, grids, transfer, R_, extras).astype(np.float64)
        mu, sd = X.mean(0), X.std(0)
        sd[sd == 0] = 1.0
        ym, ys = R.mean(0), R.std(0)
        net = fa.train_net((X - mu) / sd, (R - ym) / ys, a.epochs, a.seed)
        Xt = (frt.features(ga_te, grids, transfer, R_, extras) - mu) / sd
        with torch.no_grad():
            pred = net(torch.from_numpy(Xt.astype(np.float32))).numpy().astype(np.float64) * ys + ym
        row = {"n_features": int(len(mu)), "residual_r2": r2(Rt, pred),
               "total_r2": r2(Ft, Gt + pred), "total_rel_l1": float(np.abs(Ft - Gt - pred).sum() / np.abs(Ft).sum())}
        res["sets"][name] = row
        print(f"{name}: residual R^2 {row['residual_r2']:.3f}; grid EOS + predicted residual: R^2 of the force "
              f"{row['total_r2']:.3f}, rel. L1 {row['total_rel_l1']:.3f}", flush=True)
        if a.rollouts:
            model = frt.TrialModel(name, net, mu, sd, ym, ys, P, p0, P.rho0 * 9.81 * P.dx)
            row["rollouts"] = {}
            for sn in frt.SCENES:
                scene = load_scene(sn)
                t1 = time.perf_counter()
                rep = evaluate(scene, ResidualPressure(scene, model), Path(a.out) / "runs" / name.split(",")[0].replace(" ", "_")
                               / sn, frames=a.eval_frames, progress=False, video=False)
                row["rollouts"][sn] = r = frt.mc.versus_wcsph(rep)
                print(frt.mc.versus_line(f"  {sn}", r, time.perf_counter() - t1), flush=True)
    Path(a.out).mkdir(parents=True, exist_ok=True)
    write_json(Path(a.out) / "residual.json", {"args": vars(a), **res})
    print(f"wrote {Path(a.out) / 'residual.json'}")


if __name__ == "__main__":
    main()
